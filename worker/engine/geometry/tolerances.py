"""Named tolerances and defaults of the geometry package, in one place.

Every threshold the skin-volume pipeline uses to accept, reject or classify geometry lives here so a
reader can see (and a test can pin) what "degenerate", "on the outer surface" or "inside a tet" means.
"""

# A triangle whose area is below this fraction of the median area counts as degenerate (surface checks).
DEGENERATE_AREA_FRACTION = 1e-10

# Relative slack of the segment-triangle test used for self-intersection detection: hits this close to an
# edge or an end point are treated as touching, not crossing (shared edges would otherwise count).
INTERSECTION_EPS = 1e-9

# Gaussian radius (sigma, mm) over which vertex normals are averaged before the inward offset; wide enough
# that eyelid margins and the lip line are offset as a whole rather than folded.
NORMAL_SMOOTHING_RADIUS_MM = 9.0

# Passes of graph smoothing applied to a piecewise (per-region) thickness field so region borders taper.
THICKNESS_SMOOTHING_ITERATIONS = 20

# fTetWild envelope, relative to the bounding-box diagonal: how far the meshed boundary may stray from the
# input shell. 1e-3 of the demo face's ~270 mm diagonal is ~0.27 mm.
TETWILD_EPSILON_REL = 1e-3

# A meshed boundary face is classified by the shell triangle its vertices project to; a vertex farther than
# this from the shell (relative to the target edge length) is reported as unclassified.
TAG_DISTANCE_FRACTION_OF_EDGE = 0.5

# Groups of tets joined to the rest only along edges or at points, and smaller than this fraction of
# the skin's volume, are mesher debris and dropped (tetmesh.without_debris): one 0.36 mm³ tet was seen.
DEBRIS_VOLUME_FRACTION = 1e-3

# Tets whose minimum dihedral angle is below this are called degenerate by the quality report.
DEGENERATE_DIHEDRAL_DEG = 1.0

# Number of nearest tets (by centroid) searched when locating an embedded point.
EMBED_CANDIDATE_TETS = 32

# Number of nearest boundary faces (by centroid) searched for a surface point's side (embedding.tets_by_side).
EMBED_CANDIDATE_FACES = 24

# Points farther than this outside every tet make the embedding fail (mm). fTetWild drops the slivers of
# volume where a face shell crosses itself (nostril pockets, eyelid margins), leaving a few scan vertices
# millimetres outside; they are embedded in their nearest tet and reported, not refused.
EMBED_MAX_OUTSIDE_MM = 8.0

# Shell repair (shell.build_shell): where the simple shell crosses itself, inner triangles are trimmed within
# a geodesic radius of the crossing wall's loop or of the pocket; the radius grows by a step near crossings
# that remain (within the reach), up to the maximum, for at most this many rounds. The trimmed edge is
# smoothed by a morphological opening of this radius.
SHELL_TRIM_STEP_MM = 2.0
SHELL_TRIM_REACH_MM = 8.0
SHELL_TRIM_MAX_MM = 30.0
SHELL_TRIM_OPENING_MM = 2.0
SHELL_REPAIR_ITERATIONS = 40
# The least silicone between the face (a nostril pocket) and a core under it (mm); the pocket's trim grows
# until no face vertex over the core is closer.
SHELL_CORE_CLEARANCE_MM = 3.0
