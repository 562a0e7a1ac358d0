"""CAD core: DeepCAD JSON <-> (N, 17) vectors <-> OpenCascade solids, STEP and points.

No torch here: everything above builds on this.
"""

from . import macro
from .curves import Arc, Circle, Line, Loop, Profile
from .errors import CADError, CADFormatError, InvalidSolidError
from .fusion360 import load_fusion360_json, parse_fusion360
from .h5io import read_vec, write_vec
from .json_io import load_json, parse_json
from .plane import ENCODINGS, SketchPlane
from .sequence import CADSequence, Extrude

__all__ = [
    "macro", "Arc", "Circle", "Line", "Loop", "Profile", "CADError", "CADFormatError",
    "InvalidSolidError", "read_vec", "write_vec", "load_json", "parse_json", "ENCODINGS",
    "SketchPlane", "CADSequence", "Extrude", "load_fusion360_json", "parse_fusion360",
]
