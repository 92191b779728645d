"""Agreement with an established FEM code: sfepy's total-Lagrangian neo-Hookean on the same mesh.

A cantilever clamped at x = 0 and bent by a prescribed 40° rotation of its free end (about the end
face's centre); both codes ramp the rotation over the same load steps and must agree on every node's
displacement to 1e-6 relative.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from worker.engine.fem import Dirichlet, ElasticBody, NeoHookean, solve_static
from worker.engine.fem.structured import box_tet_mesh
from worker.engine.fem.tolerances import NewtonTolerances


def test_cantilever_bent_by_end_rotation_matches_sfepy(sfepy_peer):
    from sfepy.base.base import output

    output.set_output(quiet=True)
    length = 30.0
    mesh = box_tet_mesh((length, 6.0, 6.0), (10, 2, 2))
    X = mesh.points_mm
    material = NeoHookean(78_000.0, 0.45)
    clamped = np.flatnonzero(np.isclose(X[:, 0], 0.0))
    end = np.flatnonzero(np.isclose(X[:, 0], length))
    rotation = Rotation.from_euler("z", 40, degrees=True).as_matrix()
    transform = np.eye(4)
    transform[:3, :3] = rotation
    transform[:3, 3] = X[end].mean(axis=0) - rotation @ X[end].mean(axis=0)
    end_constraint = Dirichlet.transform(end, transform)
    steps = 4

    ours = solve_static(
        ElasticBody(mesh, material),
        [Dirichlet.displacement(clamped, [0, 0, 0]), end_constraint],
        load_steps=steps,
        tolerances=NewtonTolerances(relative_residual=1e-11),
    )
    assert ours.converged
    peer, _ = sfepy_peer.solve_with_sfepy(
        X,
        mesh.tets,
        material.shear_modulus_mpa,
        material.bulk_modulus_mpa,
        {
            "clamped": (clamped, lambda t, coors: np.zeros((len(clamped), 3))),
            "end": (end, lambda t, coors: end_constraint.targets_at(t, X) - X[end]),
        },
        load_steps=steps,
    )
    displacement = ours.x_mm - X
    assert np.abs(displacement).max() > 2.5  # end corners swing ~3 mm: a 40° rotation, far from linear
    assert np.abs(peer - displacement).max() <= 1e-6 * np.abs(displacement).max()
