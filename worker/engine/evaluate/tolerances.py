"""Every tolerance and default of the evaluation package, in one named place.

The colour scale follows the paper's error plots (Figs. 9-10: blue 0 mm -> red 4 mm); the area
thresholds are the two figures the validation reports (the paper's "less than 4 mm everywhere" and a
tighter 1 mm band). ICP settings are chosen so a noisy, partial scan converges to well below 0.05 mm.
"""

from __future__ import annotations

# Colour scale of error maps (mm): blue at the low end, red at the high end.
COLOR_SCALE_MIN_MM = 0.0
COLOR_SCALE_MAX_MM = 4.0
COLORMAP = "jet"

# Area fractions reported by every error map.
AREA_THRESHOLDS_MM = (1.0, 4.0)

# A closest point counts as "overlapping" when the offset to the target leaves it within this angle
# of the target's normal (else the nearest point sits on the target's border: no overlap there).
OVERLAP_MAX_ANGLE_DEG = 30.0
# ... and when the two surfaces' normals there differ by more than this (a different part of B).
OVERLAP_MAX_NORMAL_ANGLE_DEG = 60.0
# ... and when it is farther than this fraction of B's bounding-box diagonal.
OVERLAP_MAX_DISTANCE_FRACTION = 0.1
# Below this fraction of surface A's area overlapping surface B, the comparison is refused.
MIN_OVERLAP_AREA_FRACTION = 0.2

# ICP (point-to-plane, robust weights).
ICP_MAX_ITERATIONS = 100
ICP_STEP_ROTATION_RAD = 1e-7  # converged when a step rotates less than this ...
ICP_STEP_TRANSLATION_MM = 1e-5  # ... and translates less than this
ICP_TRIM_FRACTION = 0.1  # drop this fraction of worst residuals each iteration (outliers)
ICP_HUBER_SCALE = 1.5  # Huber threshold = this x robust sigma (MAD) of the residuals
ICP_MAX_SAMPLE_POINTS = 20000  # source points used per iteration (all of them below this)
ICP_PCA_PROBE_ITERATIONS = 15  # iterations spent on each PCA sign hypothesis before choosing
ICP_MIN_INLIER_FRACTION = 0.2  # fewer inliers than this after alignment: "no overlap"

# A surface must not have degenerate triangles larger than this many (area below 1e-12 mm^2 is
# numerically zero and breaks normals).
DEGENERATE_AREA_MM2 = 1e-12
