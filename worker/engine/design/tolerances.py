"""Named tolerances and default weights of design optimization, in one place.

Values are relative where a scale exists (residuals relative to the first residual of a solve,
objective decrease relative to the objective) and carry their unit in the name otherwise.
"""

# Equilibrium (Newton) solves inside the adjoint method: the reduced gradient is only as exact as
# the equilibrium, so this is far below what a forward simulation needs.
EQUILIBRIUM_RESIDUAL_REL = 1e-11
EQUILIBRIUM_RESIDUAL_ABS_N = 1e-13
EQUILIBRIUM_STEP_MM = 1e-12  # a Newton step this small means the rounding floor is reached
EQUILIBRIUM_MAX_NEWTON = 60
EQUILIBRIUM_LOAD_STEPS = 4
EQUILIBRIUM_MAX_LOAD_STEPS = 32

# Outer optimization loops (adjoint Gauss-Newton and the paper's penalty Newton).
OPTIMIZER_MAX_ITERATIONS = 60
OPTIMIZER_STEP_TOL = 1e-10  # relative step in the parameters below which we stop
OPTIMIZER_OBJECTIVE_FLOOR_MM2 = 1e-18  # matching energy (mm^2) at which a zero-residual fit is done
OPTIMIZER_GRADIENT_TOL = 1e-14  # projected-gradient infinity norm (objective units / parameter)
# The adjoint Gauss-Newton stops when the first-order optimality |P(z - g) - z|_inf has fallen to
# this share of its value at the start (a scale-free criterion: the objective's units and size
# change with the number of matching points and poses).
OPTIMALITY_REL = 1e-4
OPTIMIZER_DECREASE_REL = 1e-8  # ... and the model's step promises at most this share of it
# Its Levenberg-Marquardt damping (relative to the Gauss-Newton diagonal, Marquardt's scaling):
BOUND_TOL_REL = 1e-9  # a parameter this close to a bound (relative to its range) is at it
LM_DAMPING_START = 1e-6
LM_DAMPING_MIN = 1e-12
LM_DAMPING_MAX = 1e12  # a step this damped is a tiny scaled-gradient step: nothing left
LM_ACCEPT_RATIO = 1e-4  # accept a step that gains this share of the model's prediction
LM_MAX_TRIALS_PER_ITERATION = 8  # bounds the equilibrium work of rejected trials
# A rest tet whose volume falls below this share of its unwarped volume folds the skin (the FEM refuses
# a degenerate rest shape): a trial that does so is shortened, in the parameters that make up
# REST_FOLD_SHARE of the folded volume's loss, before any equilibrium is solved.
REST_FOLD_VOLUME_REL = 1e-3
REST_FOLD_SHARE = 0.9
# A rest tet that a trial step folded and that is now under this share of its unwarped volume is at its
# fold: a constraint of the rest mesh (as a bound is one of the box), with a multiplier in the KKT
# residual that the optimizer stops on.
FOLD_ACTIVE_REL = 0.1
# The model step keeps every tet that a trial folded at this share of its unwarped volume or more (to
# first order), by a hinge this many times the Gauss-Newton Hessian's largest diagonal.
FOLD_MARGIN_REL = 0.05
FOLD_HINGE_STIFFNESS = 1e6
FOLD_SLACK_REL = 1e-3  # a step may miss a fold's floor by this share of it (the hinges' softness is far less)
# ... and a tet already under its floor may lose this share of that slack per step: none at all, and the
# hinges' softness alone stopped every step on the face; the slack itself, and steps crept along a
# fold forever, each gaining more than OPTIMIZER_DECREASE_REL.
FOLD_CREEP_REL = 1e-4
# Fold trials solve no equilibrium and do not count against LM_MAX_TRIALS_PER_ITERATION; this many in a
# row with no accepted step between ends the run (each quarters the folding parameters' radius).
LM_MAX_FOLDS_IN_A_ROW = 60
GN_RESIDUAL_CURVATURE = True  # add NL2SOL's secant estimate of sum_i r_i d2 r_i to the model
LINE_SEARCH_SHRINK = 0.5
LINE_SEARCH_MAX = 30
ARMIJO_C = 1e-4

# Regularization (eq. 15) and fabrication penalties. gamma_undef multiplies W(X(p), X(1)) in N mm and
# adds to an objective in mm^2, so it has unit mm/N; small, since it only has to keep elements valid.
GAMMA_UNDEF_MM_N = 1e-6
GAMMA_FABRICATION = 1e3  # weight of squared violations (alpha > 1, thickness < minimum, mm^2)
GAMMA_ACTUATION_RANGE = 1e3  # penalty method: squared excursion of p_act outside its range

# Penalty method (eq. 10): gamma = PENALTY_WEIGHT / k^2 with k the median stiffness diagonal (N/mm),
# so a residual force of one k*mm costs PENALTY_WEIGHT times a matching error of one mm.
PENALTY_WEIGHT = 1e3
PENALTY_MAX_STATE_UNKNOWNS = 200_000  # see penalty.check_penalty_size
PENALTY_DAMPING_START = 1e-12  # Levenberg shift (relative to the Hessian diagonal) when needed

# Thickness parameterization.
ALPHA_MIN = 0.2  # lowest warp factor a true bound allows (thinning to 20 %)
ALPHA_MAX = 1.0  # never thicker than the gap allows (paper: penalty above one)
MLS_KERNEL_SPACING_FACTOR = 1.3  # Gaussian kernel width relative to the mean sample spacing
