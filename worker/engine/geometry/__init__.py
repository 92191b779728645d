"""Skin-volume geometry: from the neutral face scan and a head surface to a tagged tet mesh (paper Sec. 3/9).

Pipeline: `load_surface` (vertex order kept) → `offset_inward` or a head surface → `build_shell` (closed
along every boundary loop) → `tetrahedralize_shell` (fTetWild in a private temp dir) → `quality_report`,
and `embed_points` for the matrix S of eq. 11. Everything is in millimetres.
"""

from .embedding import Embedding, embed_points, embed_surface
from .shell import INNER, OUTER, RIM, Shell, build_shell
from .surface import (
    Surface,
    boundary_loops,
    check_manifold,
    check_no_self_intersections,
    load_surface,
    offset_inward,
    save_surface,
    self_intersecting_pairs,
    smoothed_vertex_normals,
)
from .tetmesh import (
    SkinMesh,
    boundary_faces,
    check_mesher_settings,
    check_tet_bound,
    min_dihedral_angles_deg,
    quality_report,
    read_skin_vtu,
    tet_volumes_mm3,
    tetrahedralize_shell,
    write_skin_vtu,
)

__all__ = [
    "Embedding",
    "embed_points",
    "embed_surface",
    "INNER",
    "OUTER",
    "RIM",
    "Shell",
    "build_shell",
    "Surface",
    "boundary_loops",
    "check_manifold",
    "check_no_self_intersections",
    "load_surface",
    "offset_inward",
    "save_surface",
    "self_intersecting_pairs",
    "smoothed_vertex_normals",
    "SkinMesh",
    "boundary_faces",
    "min_dihedral_angles_deg",
    "quality_report",
    "read_skin_vtu",
    "tet_volumes_mm3",
    "tetrahedralize_shell",
    "write_skin_vtu",
    "check_mesher_settings",
    "check_tet_bound",
]
