"""Design optimization (paper Sec. 6): actuation parameters per expression and skin thickness over many
expressions, by the paper's penalty method or by the adjoint method with exact equilibria.

Entry points: `validate_thickness_recovery` (the Sec. 9 validation, `facecloning validate`) and
`optimize_design` (`facecloning optimize`). The building blocks are W(x, X) with its mixed derivative
d(dW/dx)/dX on the FEM's neo-Hookean body (`elastic`), the head's links and targets (`head_poses`),
the thickness parameterization and MLS warp (`thickness`), the problem description (`problem`), the
two optimizers (`adjoint`, `penalty`) and the choice of the most informative poses for the thickness
(`selection`).
"""

from .adjoint import DesignResult, optimize_adjoint
from .elastic import ElasticModel
from .optimize import optimize_design
from .penalty import optimize_penalty
from .problem import DesignProblem, FixedRig, Pose, TransformRig, embedding_matrix
from .selection import PoseSelection, select_poses
from .thickness import ThicknessField, build_thickness_field, mls_weights, place_samples
from .validation import validate_thickness_recovery

__all__ = [
    "DesignResult",
    "optimize_adjoint",
    "optimize_penalty",
    "ElasticModel",
    "DesignProblem",
    "FixedRig",
    "Pose",
    "TransformRig",
    "embedding_matrix",
    "ThicknessField",
    "build_thickness_field",
    "mls_weights",
    "place_samples",
    "validate_thickness_recovery",
    "optimize_design",
    "PoseSelection",
    "select_poses",
]
