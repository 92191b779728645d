"""Fabrication: the skin as a watertight STL and a printable injection mold (core + outer parts).

`make_mold` is the `facecloning mold` entry point; `build_mold` makes the parts of a labelled closed
skin surface, `split_core` cuts the core where the skin cannot be peeled off it, and `check_parts`
judges their demoldability. Booleans by manifold3d.
"""

from .core_split import split_core
from .demolding import check_parts
from .files import make_mold, mold_from_skin
from .mold import Mold, MoldParameters, MoldPart, build_mold
from .skin import INNER, OUTER, RIM, SkinSurface, check_watertight, skin_surface_from_tets, write_stl

__all__ = [
    "INNER",
    "OUTER",
    "RIM",
    "Mold",
    "MoldParameters",
    "MoldPart",
    "SkinSurface",
    "build_mold",
    "check_parts",
    "check_watertight",
    "make_mold",
    "mold_from_skin",
    "skin_surface_from_tets",
    "split_core",
    "write_stl",
]
