"""Importing the core of facegeo loads no GL, VTK, OpenCV or dlib (as pyvista's test_vtk_not_loaded).

Each check runs in a fresh interpreter: the test process itself has long imported everything.
"""

import json
import subprocess
import sys

import pytest

CORE = ("facegeo", "facegeo.fit", "facegeo.models", "facegeo.flow", "facegeo.camera", "facegeo.mesh")
HEAVY = ("pyrender", "pyvista", "cv2", "dlib", "OpenGL", "vtk", "vtkmodules")


def _loaded_after(modules) -> list:
    code = ("import importlib, json, sys\n"
            f"for m in {list(modules)!r}:\n"
            "    importlib.import_module(m)\n"
            f"print(json.dumps(sorted(k for k in sys.modules if k.split('.')[0] in {list(HEAVY)!r})))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_core_imports_pull_in_no_heavy_module():
    assert _loaded_after(CORE) == []


def test_the_check_sees_a_heavy_import():
    """The probe itself works: importing the pyvista inspection layer is reported."""
    pytest.importorskip("pyvista")
    assert "pyvista" in _loaded_after(["facegeo", "pyvista"])
