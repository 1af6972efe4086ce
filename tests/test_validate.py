import numpy as np
import pytest

from facegeo.errors import FacegeoError, ShapeError
from facegeo.validate import check_array, check_faces, check_size, check_vertices


def test_check_array_converts_and_is_contiguous():
    a = np.arange(12, dtype=np.float32).reshape(4, 3)[::2]
    out = check_vertices("v", a)
    assert out.dtype == np.float64 and out.flags.c_contiguous and out.shape == (2, 3)


def test_messages_name_argument_and_shapes():
    with pytest.raises(ShapeError, match=r"pts: expected shape \(68, 2\), got \(67, 2\)"):
        check_array("pts", np.zeros((67, 2)), (68, 2))
    with pytest.raises(ShapeError, match="NaN"):
        check_vertices("v", [[0, np.nan, 0]])
    with pytest.raises(ShapeError, match="integer"):
        check_faces("f", [[0, 1, 2.5]])
    with pytest.raises(ShapeError, match=r"\[0, 3\)"):
        check_faces("f", [[0, 1, 3]], n_vertices=3)
    with pytest.raises(ShapeError, match="numeric"):
        check_array("s", np.array(["a", "b"]), (2,))


def test_errors_subclass_builtins():
    with pytest.raises(ValueError):
        check_size("size", (0, 5))
    assert issubclass(ShapeError, FacegeoError)
    assert check_size("size", 7) == (7, 7)
    assert check_size("size", (3, 4)) == (3, 4)
