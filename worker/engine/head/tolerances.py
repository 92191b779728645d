"""Named thresholds of the head package (actuator-to-link map and link selection)."""

# An actuator "affects" a link coordinate when, over its range, its fitted linear+square contribution
# moves that coordinate by more than this (translation mm / rotation rad). Well above the 0.1 mm tracking
# noise of a marker, well below any intended motion.
AFFECT_TRANSLATION_MM = 0.3
AFFECT_ROTATION_RAD = 0.005

# Leave-out validation folds used by `QuadraticMap.validate`.
VALIDATION_FOLDS = 5

# Relative slack on actuator limits before a value counts as out of range (float round-off in CSVs).
RANGE_SLACK = 1e-9

# Head layout proposal (`propose.py`). A real head's anchors are pads of a few mm glued under the skin.
PAD_RADIUS_MM = 4.0
# ... holding at least this many scan vertices where the scan is coarser than the pad (a rigid fit needs
# three points off a line; the ICT chin has 9 mm edges).
MIN_PAD_VERTICES = 4
# Candidate pads are seeded this far apart over the moving skin: the anchors found lie within about
# half of it (plus the pad's own fit) of the best place.
CANDIDATE_SPACING_MM = 4.0
# Skin whose RMS displacement over the expressions is below this is not a candidate (it needs no drive).
MOVING_RMS_MM = 0.5
# Two proposed anchors are at least this far apart (mechanism clearance; it also keeps one region of
# motion from being claimed twice).
MIN_ANCHOR_SPACING_MM = 15.0
# The skin beyond a pad follows it with a weight exp(-(d / INFLUENCE_MM)^2 / 2) of its geodesic distance
# d from the pad's edge, cut at 3 INFLUENCE_MM: a proxy for the skin's stiffness, used only to score
# layouts against each other (the FEM fit in design/ measures what the real skin does).
INFLUENCE_MM = 10.0
# Anchors chosen per actuator before they are coupled into actuators (one motor may drive several
# anchors through a linkage, as a jaw carries the chin and the lower lip).
DRIVES_PER_ACTUATOR = 2
# ... but an anchor drive joins only while it raises the mean reach by this much (smaller gains fix the
# influence model's falloff rather than drive the face: 0.2-0.3 % each on the known layout of the tests).
MIN_DRIVE_GAIN = 0.005
# Principal directions offered per pad (its motion across the expressions is at most this many-fold).
DIRECTIONS_PER_PAD = 2
# The still rim is the band this wide along the outer boundary (the demo head's rim band is 6 mm) ...
STILL_RIM_BAND_MM = 8.0
# ... of rim vertices that move less than this in every expression are glued (the static rim link). Not less:
# ICT's brow shapes drag the whole forehead rim by 1-2 mm, and a head must hold its skin somewhere.
STILL_MM = 2.0
# Actuator ranges: the expressions' extent plus this share on each side.
RANGE_MARGIN = 0.1
# Calibration samples generated from the proposed mechanism (noise-free: it is exact by construction).
PROPOSAL_CALIBRATION_SAMPLES = 120
