"""The animatronic head (paper Sec. 7): actuators, attachment links, the quadratic map m(p_act) from
actuator values to link poses, and pose simulation (`simulate_pose`, the `facecloning simulate-pose`
entry point)."""

from .actuators import Actuator, check_actuation, clamp_actuation, parse_actuation, rest_actuation
from .links import link_constraints, scan_vertex_under, select_link_nodes, select_region
from .mapping import POSE_COORDS, QuadraticMap, matrix_to_pose, pose_to_matrix
from .simulate import PoseModel, build_pose_model, simulate_pose

__all__ = [
    "Actuator",
    "check_actuation",
    "clamp_actuation",
    "parse_actuation",
    "rest_actuation",
    "link_constraints",
    "scan_vertex_under",
    "select_link_nodes",
    "select_region",
    "POSE_COORDS",
    "QuadraticMap",
    "matrix_to_pose",
    "pose_to_matrix",
    "PoseModel",
    "build_pose_model",
    "simulate_pose",
]
