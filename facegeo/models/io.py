"""Saving and loading models as ``.npz`` (no pickles).

Format (version 1): every file holds ``format = "facegeo-model"``, ``version = 1`` and ``kind``.

- ``kind = "pca"``: ``mean (3n,)``, ``basis (3n, k)``, ``stddev (k,)``, ``name`` (str), and
  ``training (s, 3n)`` when the model keeps its training shapes.
- ``kind = "expression_models"`` (a dict name -> PCAModel): ``names (E,)`` str, then for model
  ``j`` the keys above prefixed ``m{j}__`` (``m0__mean``, ...).
- ``kind = "tensor"``: ``mean (3n,)``, ``core (3n, E', I')``, ``expression_factors (E, E')``,
  ``identity_factors (I, I')``, ``expressions (E,)`` str, ``neutral_index`` int, ``name`` str.

Optional in every kind: ``faces (m, 3)`` int64 and ``landmarks`` (str, the JSON of
:meth:`facegeo.landmarks.LandmarkDefinition.to_json`), so a file is enough to fit and to write meshes.
Arrays are float64; strings are numpy unicode arrays.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import atomic_open
from ..landmarks.definition import LandmarkDefinition
from ..validate import check_faces
from .pca import PCAModel
from .tensor import TensorModel

__all__ = ["save_model", "load_model"]

_PCA_KEYS = ("mean", "basis", "stddev")


def _pca_arrays(m: PCAModel, prefix: str = "") -> dict:
    d = {prefix + "mean": m.mean, prefix + "basis": m.basis, prefix + "stddev": m.stddev,
         prefix + "name": np.str_(m.name)}
    if m.training is not None:
        d[prefix + "training"] = m.training
    return d


def save_model(path, model, *, faces=None, landmarks=None) -> Path:
    """Write a PCAModel, a dict of PCAModels or a TensorModel to ``path`` (.npz), atomically.

    ``faces`` (m, 3) and ``landmarks`` (a LandmarkDefinition) are stored when given.
    """
    d = {"format": np.str_("facegeo-model"), "version": np.int64(1)}
    if faces is not None:
        d["faces"] = check_faces("faces", faces)
    if landmarks is not None:
        if not isinstance(landmarks, LandmarkDefinition):
            raise InputError(f"landmarks: expected a LandmarkDefinition, got {type(landmarks).__name__}")
        d["landmarks"] = np.str_(json.dumps(landmarks.to_json()))
    if isinstance(model, PCAModel):
        d["kind"] = np.str_("pca")
        d.update(_pca_arrays(model))
    elif isinstance(model, TensorModel):
        d["kind"] = np.str_("tensor")
        d.update(mean=model.mean, core=model.core, expression_factors=model.expression_factors,
                 identity_factors=model.identity_factors, expressions=np.array(model.expressions, dtype=str),
                 neutral_index=np.int64(model.neutral_index), name=np.str_(model.name))
    elif isinstance(model, dict) and model and all(isinstance(m, PCAModel) for m in model.values()):
        d["kind"] = np.str_("expression_models")
        d["names"] = np.array(list(model), dtype=str)
        for j, m in enumerate(model.values()):
            d.update(_pca_arrays(m, f"m{j}__"))
    else:
        raise InputError(f"save_model: expected a PCAModel, a dict of PCAModels or a TensorModel, got {type(model).__name__}")
    path = Path(path)
    with atomic_open(path) as f:
        np.savez(f, **d)
    return path


def _pca_from(z, prefix: str, path) -> PCAModel:
    missing = [k for k in _PCA_KEYS if prefix + k not in z]
    if missing:
        raise InputError(f"{path}: model file lacks {', '.join(prefix + k for k in missing)}")
    training = z[prefix + "training"] if prefix + "training" in z else None
    name = str(z[prefix + "name"]) if prefix + "name" in z else ""
    return PCAModel(z[prefix + "mean"], z[prefix + "basis"], z[prefix + "stddev"], name, training)


def load_model(path, *, with_topology: bool = False):
    """Read a file written by :func:`save_model`: a PCAModel, a dict of PCAModels or a TensorModel.

    With ``with_topology``, return ``(model, faces or None, LandmarkDefinition or None)``.

    Raises
    ------
    InputError
        Missing file, not a facegeo model, unknown version/kind or missing arrays.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"model file not found: {path}")
    try:
        z = dict(np.load(path, allow_pickle=False))
    except Exception as exc:
        raise InputError(f"cannot read model file {path}: {exc}") from None
    if str(z.get("format", "")) != "facegeo-model":
        raise InputError(f"{path}: not a facegeo model file (no format='facegeo-model')")
    if int(z.get("version", -1)) != 1:
        raise InputError(f"{path}: unsupported model file version {z.get('version')}")
    model = _model_from(z, path)
    if not with_topology:
        return model
    faces = check_faces("faces", z["faces"]) if "faces" in z else None
    landmarks = None
    if "landmarks" in z:
        try:
            landmarks = LandmarkDefinition.from_json(json.loads(str(z["landmarks"])))
        except Exception as exc:
            raise InputError(f"{path}: malformed landmark definition: {exc}") from None
    return model, faces, landmarks


def _model_from(z: dict, path):
    kind = str(z.get("kind", ""))
    if kind == "pca":
        return _pca_from(z, "", path)
    if kind == "expression_models":
        if "names" not in z:
            raise InputError(f"{path}: model file lacks names")
        return {str(n): _pca_from(z, f"m{j}__", path) for j, n in enumerate(z["names"])}
    if kind == "tensor":
        keys = ("mean", "core", "expression_factors", "identity_factors", "expressions", "neutral_index")
        missing = [k for k in keys if k not in z]
        if missing:
            raise InputError(f"{path}: tensor model file lacks {', '.join(missing)}")
        return TensorModel(z["mean"], z["core"], z["expression_factors"], z["identity_factors"],
                           tuple(str(e) for e in z["expressions"]), int(z["neutral_index"]),
                           str(z.get("name", "")))
    raise InputError(f"{path}: unknown model kind {kind!r}")
