"""Material fitting: neo-Hookean parameters of silicone samples from force-displacement measurements.

Paper Sec. 4 and 9: samples are pulled (a bar) and compressed (a cylinder); virtual counterparts of the
tests run with the engine FEM, and the parameters whose simulated forces (and, optionally, surface
displacements) best match the measurements are found by simulated annealing plus a local refinement.
Several samples at different plasticizer fractions form a material table from which the composition
for a required stiffness is chosen. See docs/materials.md.
"""

from worker.engine.fem.material import (
    bulk_to_shear_ratio,
    shear_bulk_from_youngs_poisson,
    youngs_poisson_from_shear_bulk,
)

from .entry import build_problem, fit_material_files, fit_material_table, interpolate_fraction
from .experiments import Sweep, SweepFailed, VirtualExperiment
from .fitting import FitResult, Problem, fit
from .measurements import Curve, DisplacementField, read_curves, read_displacement_fields
from .specimens import (
    DEFAULT_COMPRESSION_SPECIMEN,
    DEFAULT_TENSION_SPECIMEN,
    Specimen,
    SpecimenMesh,
    mesh_specimen,
    parse_specimen,
)

__all__ = [
    "DEFAULT_COMPRESSION_SPECIMEN",
    "DEFAULT_TENSION_SPECIMEN",
    "Curve",
    "DisplacementField",
    "FitResult",
    "Problem",
    "Specimen",
    "SpecimenMesh",
    "Sweep",
    "SweepFailed",
    "VirtualExperiment",
    "build_problem",
    "bulk_to_shear_ratio",
    "fit",
    "fit_material_files",
    "fit_material_table",
    "interpolate_fraction",
    "mesh_specimen",
    "parse_specimen",
    "read_curves",
    "read_displacement_fields",
    "shear_bulk_from_youngs_poisson",
    "youngs_poisson_from_shear_bulk",
]
