"""Named tolerances and defaults of the material-fitting package, in one place.

The mesh sizes were chosen by the refinement study in `docs/materials.md` (benchmarks/bench_material_fit.py
reruns it): with the default boundary conditions the specimen force differs from the Richardson-extrapolated
value by less than 0.5 % at the largest strain of the default range for nu <= 0.47 (clamped bar 0.32 %;
sliding grips and frictionless platens are exact). At nu = 0.49 the clamped bar is at 0.87 % (locking), and
the bonded-platen option is far coarser (8 %); docs/materials.md lists these limits.
"""

# Poisson's ratio used when the data cannot determine it (the paper's cured skin: E = 78 kPa, nu = 0.47).
DEFAULT_POISSON_RATIO = 0.47
# Search interval of the global stage over nu; linear tetrahedra lock beyond ~0.49, so we stop there.
POISSON_RATIO_BOUNDS = (0.30, 0.49)
# nu counts as determined by the data when its standard error is at most this: two standard errors within
# 0.01 (a 1-sigma rule would miss by more than 0.01 one time in three).
POISSON_RATIO_IDENTIFIED_STDERR = 0.005
# Sweeps are cached per nu rounded to this many decimals (finer differences are below the FEM's accuracy).
POISSON_RATIO_CACHE_DECIMALS = 5
# Step of the finite-difference derivative of the sweep with respect to nu (Jacobian, standard errors).
POISSON_RATIO_FD_STEP = 2e-3

# Engineering-strain spacing of the FEM sweep; forces in between come from a cubic spline (error < 1e-4
# relative on these smooth curves, checked in the tests against a direct solve).
SWEEP_STRAIN_STEP = 0.025

# Relative residuals divide by max(|F|, floor * max|F| of the curve): near zero strain the measured force
# is load-cell noise and a pure relative error would let a handful of points dominate the fit.
RELATIVE_RESIDUAL_FLOOR = 0.10
# Points closer than this to zero strain carry no information (F = 0 by construction) and are dropped.
MIN_ABS_STRAIN = 1e-6

# Element edge (mm) at the loaded face of the eighth-symmetry specimen meshes (refinement study in
# docs/materials.md); cells grow by MESH_GROWTH per cell away from it, up to MESH_COARSE_FACTOR x that size.
BAR_CLAMPED_ELEMENT_SIZE_MM = 0.25
CYLINDER_BONDED_ELEMENT_SIZE_MM = 1.0
# Sliding grips / frictionless platens: homogeneous deformation, exact on any mesh; just a few cells.
HOMOGENEOUS_ELEMENT_SIZE_MM = 5.0
MESH_GROWTH = 1.3
MESH_COARSE_FACTOR = 8.0

# Below this many degrees of freedom the sweeps use SciPy's SuperLU instead of the default PARDISO.
SMALL_SYSTEM_DOFS = 20000

# dual_annealing budget over nu (each evaluation is one cached FEM sweep per specimen).
ANNEALING_MAXFUN = 20
ANNEALING_SEED = 0
