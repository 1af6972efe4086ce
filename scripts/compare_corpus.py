"""Compare the meshes of two corpus folders: how far the stored coordinates moved.

    python scripts/compare_corpus.py OLD NEW

Used once for generator 1.0 -> 1.1 (coordinates rounded to 1e-6 mm before the float32 cast):
    mkdir /tmp/corpus-1.0 && git archive 52defdd meshes_synth | tar -x -C /tmp/corpus-1.0
    python scripts/compare_corpus.py /tmp/corpus-1.0/meshes_synth meshes_synth
Exits 1 unless every coordinate lies within 0.5e-6 mm + one float32 step of the old one, the
faces are identical and the colours unchanged.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def compare(old, new) -> dict:
    from facegeo.mesh import read_mesh

    old, new = Path(old), Path(new)
    files = sorted(p.name for p in old.glob("*.ply"))
    worst = ratio = 0.0
    changed = values = colours = 0
    faces_same = True
    for name in files:
        a, b = read_mesh(old / name), read_mesh(new / name)
        faces_same &= bool(np.array_equal(a.faces, b.faces))
        colours += int(np.count_nonzero(a.colors != b.colors))
        d = np.abs(a.vertices - b.vertices)
        step = np.spacing(np.abs(a.vertices).astype(np.float32)).astype(np.float64)
        worst = max(worst, float(d.max()))
        ratio = max(ratio, float((d / (0.5e-6 + step)).max()))
        changed += int(np.count_nonzero(d))
        values += d.size
    return {"files": len(files), "changed": changed, "values": values, "max_mm": worst, "bound_ratio": ratio,
            "faces_same": faces_same, "colours_changed": colours}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    r = compare(*argv)
    print(f"{r['files']} meshes; coordinates changed {r['changed']} / {r['values']} "
          f"({100 * r['changed'] / max(r['values'], 1):.1f}%); max |new - old| {r['max_mm']:.3g} mm; "
          f"max |new - old| / (0.5e-6 mm + float32 step) {r['bound_ratio']:.3f}; faces identical {r['faces_same']}; "
          f"colour bytes changed {r['colours_changed']}")
    ok = r["files"] > 0 and r["bound_ratio"] <= 1.0 and r["faces_same"] and r["colours_changed"] == 0
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
