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
