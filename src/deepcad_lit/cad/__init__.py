"""CAD core: DeepCAD JSON <-> (N, 17) vectors <-> OpenCascade solids, STEP and points.

No torch here: everything above builds on this.
"""

from . import macro
from .curves import Arc, Circle, Line, Loop, Profile
from .errors import CADError, CADFormatError, InvalidSolidError, UsageError
from .fusion360 import load_fusion360_json, parse_fusion360
from .h5io import read_vec, write_vec
from .json_io import load_json, parse_json
from .plane import ENCODINGS, SketchPlane
from .sequence import CADSequence, Extrude

__all__ = [
    "macro", "Arc", "Circle", "Line", "Loop", "Profile", "CADError", "CADFormatError",
    "InvalidSolidError", "UsageError", "read_vec", "write_vec", "load_json", "parse_json",
    "ENCODINGS", "SketchPlane", "CADSequence", "Extrude", "load_fusion360_json",
    "parse_fusion360",
]

# Solids, STEP / STL and surface points are loaded on first use, not with the package:
# importing the kernel (build123d, OpenCascade) takes seconds, and most users of the format
# (data loading, training) never build a solid.
_KERNEL_EXPORTS = {"build_solid": "solid", "check_solid": "solid", "export_step": "solid",
                   "export_stl": "solid", "sample_points": "points"}
__all__ += list(_KERNEL_EXPORTS)


def __getattr__(name: str):
    if name in _KERNEL_EXPORTS:
        import importlib
        return getattr(importlib.import_module(f".{_KERNEL_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
