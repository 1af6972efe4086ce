"""The fast model selection of ``fit_single`` (``full_fits``) against fitting every model, on SFM validation data.

What ``facegeo fit --model sfm`` runs is a model selection over the per-expression models of 64
sampled SFM identities. With the "sfm" family's :data:`facegeo.fit.defaults.SELECTION_FULL_FITS`
it fits one shared ranking fit, ranks every model by a closed-form solve at that fit's camera and
jaw, and fits only the best few fully (:func:`facegeo.fit.fit_single`). This script measures, on
validation data only (SFM scenes of seeds 3000+k, both kinds, 1 px landmark noise, as
``benchmarks/eval_fit.py --model sfm`` uses them for validation):

- agreement: the fraction of photos where the fast selection chooses the model the full selection
  (``full_fits=None``) chooses;
- accuracy: the single fits' pose (deg), mesh (mm) and flow (fraction of the true flow) errors of
  the scenes (:func:`facegeo.testing.fitscenes.score`), mean over the scenes (pose also median);
- CPU time per selection (ms, median over the photos of the fastest of ``--repeats`` runs).

Variants: every model fully (``full_fits=None``), ``full_fits`` 1, 2 and 3, and with 2, the ranking
fit's identity components (:data:`facegeo.fit.defaults.SELECTION_RANKING_COMPONENTS`) at 0, 10 and
all. ``--franck N`` also scores the agreement on the first N hand-labelled franck frames
(``benchmarks/data/franck_expression_labels.json``, landmarks from facegeo's detector: needs dlib).

Run::

    python benchmarks/eval_fast_selection.py [--seeds 16] [--franck 62] [--repeats 3]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout

VARIANTS = [("every model", None, None), ("full_fits 1", 1, None), ("full_fits 2", 2, None),
            ("full_fits 3", 3, None), ("full_fits 2, 0 components", 2, 0), ("full_fits 2, all components", 2, 10 ** 6)]
"""(label, full_fits, ranking components or None for the stored value)."""


def franck_landmarks(data: Path, n: int) -> list:
    """Detected landmarks (68, 2) of the first ``n`` hand-labelled franck frames (in frame order)."""
    import cv2

    from facegeo.landmarks.detect import detect_landmarks

    labels = json.loads((Path(__file__).resolve().parent / "data" / "franck_expression_labels.json").read_text())
    cap = cv2.VideoCapture(str(data / "video" / "franck.webm"))
    out = []
    for f in sorted(int(k) for k in labels["labels"])[:n]:
        cap.set(cv2.CAP_PROP_POS_FRAMES, f)
        ok, image = cap.read()
        if ok:
            out.append(detect_landmarks(image))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=16, help="validation identities per kind (seeds 3000+k)")
    p.add_argument("--franck", type=int, default=0, help="also the agreement on this many franck frames")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per photo (fastest kept)")
    args = p.parse_args(argv)

    import facegeo.fit.single as single
    from facegeo.fit import fit_single
    from facegeo.models.sfm import load_sfm
    from facegeo.paths import shared_data_dir
    from facegeo.testing.fitscenes import noisy_landmarks, score
    from facegeo.testing.sfm_scenes import make_sfm_scene

    data = shared_data_dir()
    if data is None or not (data / "sfm").is_dir():
        print("shared data (sfm/) not found: set FACEGEO_DATA", file=sys.stderr)
        return 2
    sfm = load_sfm(data / "sfm", n_identities=64)       # as the CLI's --model sfm
    models = sfm.expression_models
    scenes = [make_sfm_scene(3000 + s, kind, sfm) for s in range(args.seeds) for kind in ("pure", "mixed")]
    photos = [(sc, noisy_landmarks(sc, 1.0)) for sc in scenes]
    extra = franck_landmarks(data, args.franck) if args.franck else []
    stored = single.SELECTION_RANKING_COMPONENTS
    reference, lines = {}, []
    for label, full_fits, components in VARIANTS:
        single.SELECTION_RANKING_COMPONENTS = stored if components is None else components
        try:
            def fit(x):
                return fit_single(x, models, sfm.landmarks, family="sfm", full_fits=full_fits)

            rows, names, times = [], [], []
            for sc, (xt, xr) in photos:
                ft, fr = fit(xt), fit(xr)
                rows.append((sc.kind, score(sc, ft, fr, sfm.faces)))
                names += [ft.model_name, fr.model_name]
                best = float("inf")
                for _ in range(args.repeats):
                    t0 = time.process_time()
                    fit(xt)
                    best = min(best, time.process_time() - t0)
                times.append(best * 1e3)
            names_franck = [fit(x).model_name for x in extra]
        finally:
            single.SELECTION_RANKING_COMPONENTS = stored
        if full_fits is None:
            reference = {"scenes": names, "franck": names_franck}
        agree = np.mean(np.array(names) == np.array(reference["scenes"]))
        cells = [label, f"{agree:.3f}"]
        if extra:
            cells.append(f"{np.mean(np.array(names_franck) == np.array(reference['franck'])):.3f}")
        for kind in ("pure", "mixed"):
            r = [m for k, m in rows if k == kind]
            cells += [f"{np.mean([m['pose'] for m in r]):.3f}", f"{np.median([m['pose'] for m in r]):.3f}",
                      f"{np.mean([m['mesh'] for m in r]):.3f}", f"{np.mean([m['flow'] for m in r]):.3f}"]
        cells.append(f"{np.median(times):.1f}")
        lines.append("| " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
    head = ["variant", "agreement (scenes)"] + (["agreement (franck)"] if extra else [])
    head += [f"{kind} {m}" for kind in ("pure", "mixed") for m in ("pose deg", "pose median", "mesh mm", "flow")]
    head.append("CPU ms")
    print(f"\nSFM validation scenes (seeds 3000-{3000 + args.seeds - 1}, both kinds, 1 px), load average "
          f"{os.getloadavg()[0]:.2f}\n")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
