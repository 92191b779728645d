"""The project bundle (format 1): reading, validating and summarizing it (`check_bundle`) and meshing its
skin (`mesh_bundle`). See docs/bundle-format.md."""

from .check import check_bundle
from .format import (
    FORMAT_VERSION,
    Bundle,
    LinkSpec,
    TargetSpec,
    load_bundle,
    open_bundle,
    read_calibration,
    write_calibration,
)
from .meshing import bundle_shell, inner_surface_vertices, mesh_bundle, skin_mesh_for

__all__ = [
    "check_bundle",
    "FORMAT_VERSION",
    "Bundle",
    "LinkSpec",
    "TargetSpec",
    "load_bundle",
    "open_bundle",
    "read_calibration",
    "write_calibration",
    "bundle_shell",
    "inner_surface_vertices",
    "mesh_bundle",
    "skin_mesh_for",
]
