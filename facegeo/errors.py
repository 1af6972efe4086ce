"""The exceptions facegeo raises, all subclassing built-ins so callers can catch either."""


class FacegeoError(Exception):
    """Base class of every facegeo error."""


class ShapeError(FacegeoError, ValueError):
    """An array argument has the wrong shape, dtype or values (message names the argument)."""


class TopologyError(FacegeoError, ValueError):
    """Meshes that must share one face array (vertex correspondence) do not."""


class MeshFileError(FacegeoError, ValueError):
    """A mesh file is missing, unreadable or malformed."""


class UnknownNameError(FacegeoError, KeyError):
    """An identity, expression, region, model or backend name is not known."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


class BackendError(FacegeoError, RuntimeError):
    """No working offscreen GL backend (EGL / OSMesa), or the requested one failed."""


class InputError(FacegeoError, ValueError):
    """Any other invalid user input (files, options, landmark sets)."""


class MissingDependencyError(BackendError, ImportError):
    """An optional dependency (an extra such as ``facegeo[detect]``) is not installed."""
