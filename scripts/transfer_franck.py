"""Mouth transfer on two real frames of ../shared/data/video/franck.webm (detector landmarks).

Writes the picture panel committed as docs/transfer_franck.png: target (neutral frame), reference
(laughing frame), warped target (expression flow), crop region, result, 2D baseline.

    .venv/bin/python scripts/transfer_franck.py [--out docs/transfer_franck.png]

Needs the shared data folder and the ``detect`` extra (dlib).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

# Frames chosen by scanning every 10th frame with the detector: 570 has the smallest inner-lip
# gap with a frontal pose, 4110 the largest mouth opening (a laugh).
TARGET_FRAME, REFERENCE_FRAME = 570, 4110


def main(argv=None) -> int:
    from facegeo.apps.transfer import transfer
    from facegeo.corpus import Corpus
    from facegeo.video.io import read_video_frames
    from facegeo.landmarks import detect_landmarks
    from facegeo.paths import shared_data_dir
    from facegeo.viz import panel, save_png

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/transfer_franck.png")
    args = ap.parse_args(argv)
    data = shared_data_dir()
    if data is None or not (data / "video" / "franck.webm").is_file():
        print("shared data (video/franck.webm) not found; set FACEGEO_DATA", file=sys.stderr)
        return 1
    tgt, ref = read_video_frames(data / "video" / "franck.webm", [TARGET_FRAME, REFERENCE_FRAME])
    lt, lr = detect_landmarks(tgt), detect_landmarks(ref)
    corpus = Corpus.load()
    models = corpus.expression_models()
    t0 = time.perf_counter()
    full = transfer(tgt, ref, lt, lr, models, corpus.faces, corpus.landmarks, part="mouth")
    t_full = time.perf_counter() - t0
    base2d = transfer(tgt, ref, lt, lr, models, corpus.faces, corpus.landmarks, part="mouth", mode="2d")
    print(f"full transfer {t_full:.2f} s; joint fit: {full.fit.target.model_name} -> "
          f"{full.fit.reference.model_name}, RMS {full.fit.rms:.2f} px")
    if full.fit.pair == ("mixture", "mixture"):
        for name, res in (("target", full.fit.target), ("reference", full.fit.reference)):
            print(f"  {name} mixture weights: " + ", ".join(f"{e} {a:+.2f}" for e, a in zip(models, res.coefficients)
                                                            if abs(a) > 5e-3))
    crop = lambda im: np.ascontiguousarray(im[30:260, 70:290])
    ims = [tgt, ref, full.warped_target, full.intermediates["crop"], full.result, base2d.result]
    names = [f"target (frame {TARGET_FRAME})", f"reference (frame {REFERENCE_FRAME})", "warped target",
             "crop region", "result", "2D baseline"]
    save_png(args.out, panel([crop(i) for i in ims], names))
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
