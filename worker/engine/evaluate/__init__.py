"""Validation: error maps between surfaces (simulation, targets, scans) and skin thickness maps.

Distances per vertex in correspondence or by signed closest point, robust rigid alignment of scans
(ICP), area-weighted statistics, PLY/PNG outputs on the paper's colour scale (blue 0 -> red 4 mm).
The `facecloning errors` command calls `error_map_files`.
"""

from .align import Alignment, icp, kabsch, rigid_align, rotation_angle_deg, transform_points
from .distances import DistanceField, closest_point_distances, correspondence_distances
from .files import error_map_files, write_error_map
from .output import error_colors, write_scalar_ply
from .render import Panel, render_panels
from .statistics import error_statistics
from .surfaces import check_surface, load_surface, vertex_areas_mm2
from .thickness import render_thickness_comparison, thickness_mm, thickness_summary

__all__ = [
    "Alignment",
    "DistanceField",
    "Panel",
    "check_surface",
    "closest_point_distances",
    "correspondence_distances",
    "error_colors",
    "error_map_files",
    "error_statistics",
    "icp",
    "kabsch",
    "load_surface",
    "render_panels",
    "render_thickness_comparison",
    "rigid_align",
    "rotation_angle_deg",
    "thickness_mm",
    "thickness_summary",
    "transform_points",
    "vertex_areas_mm2",
    "write_error_map",
    "write_scalar_ply",
]
