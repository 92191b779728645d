"""Rest-mesh validation, orientation, structured meshes and reading meshes from files."""

from __future__ import annotations

import meshio
import numpy as np
import pytest

from worker.engine.errors import InputError
from worker.engine.fem import TetMesh, orient_positive, read_tet_mesh, validate_rest_mesh
from worker.engine.fem.mesh import signed_volumes_mm3
from worker.engine.fem.structured import box_tet_mesh, curved_shell_tet_mesh


def test_box_mesh_is_conforming_positive_and_fills_the_box():
    mesh = box_tet_mesh((4.0, 3.0, 2.0), (4, 3, 2))
    volumes = signed_volumes_mm3(mesh.points_mm, mesh.tets)
    assert mesh.n_tets == 6 * 24 and mesh.n_nodes == 5 * 4 * 3
    assert volumes.min() > 0 and volumes.sum() == pytest.approx(24.0, rel=1e-14)
    # conforming: every interior triangle is shared by exactly two tets, boundary ones by one
    faces = np.sort(mesh.tets[:, [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]].reshape(-1, 3), axis=1)
    _, counts = np.unique(faces, axis=0, return_counts=True)
    boundary_triangles = 2 * 2 * (4 * 3 + 4 * 2 + 3 * 2)
    assert set(counts) == {1, 2} and int((counts == 1).sum()) == boundary_triangles
    validate_rest_mesh(mesh)


def test_curved_shell_volume_matches_the_annular_sector():
    mesh = curved_shell_tet_mesh(
        radius_mm=50.0, angle_deg=60.0, width_mm=20.0, thickness_mm=4.0, divisions=(60, 4, 2)
    )
    volumes = signed_volumes_mm3(mesh.points_mm, mesh.tets)
    exact = np.deg2rad(60.0) / 2 * (54.0**2 - 50.0**2) * 20.0
    assert volumes.min() > 0
    assert volumes.sum() == pytest.approx(exact, rel=2e-3)  # chords under-fill the arcs slightly


def test_inverted_and_degenerate_tets_are_refused_with_count_and_place():
    mesh = box_tet_mesh((2.0, 1.0, 1.0), (2, 1, 1))
    tets = mesh.tets.copy()
    tets[[3, 7], 2], tets[[3, 7], 3] = mesh.tets[[3, 7], 3], mesh.tets[[3, 7], 2]
    with pytest.raises(InputError, match=r"2 inverted .*tet 3 at \(") as error:
        validate_rest_mesh(TetMesh(mesh.points_mm, tets))
    assert "\n" not in str(error.value)
    flat = mesh.tets.copy()
    flat[0] = [0, 1, 2, 2]  # repeated node: zero volume
    with pytest.raises(InputError, match=r"1 degenerate"):
        validate_rest_mesh(TetMesh(mesh.points_mm, flat))
    assert signed_volumes_mm3(mesh.points_mm, orient_positive(TetMesh(mesh.points_mm, tets)).tets).min() > 0


def test_mesh_container_refuses_bad_arrays():
    with pytest.raises(InputError, match="no tetrahedra"):
        TetMesh(np.zeros((4, 3)), np.zeros((0, 4), dtype=int))
    with pytest.raises(InputError, match="reference node 9"):
        TetMesh(np.zeros((4, 3)), np.array([[0, 1, 2, 9]]))
    with pytest.raises(InputError, match="non-finite"):
        TetMesh(np.full((4, 3), np.nan), np.array([[0, 1, 2, 3]]))


def test_read_tet_mesh_keeps_point_order_and_ignores_other_cells(tmp_path):
    mesh = box_tet_mesh((2.0, 1.0, 1.0), (2, 1, 1))
    path = tmp_path / "m.vtu"
    meshio.write(path, meshio.Mesh(mesh.points_mm, [("triangle", mesh.tets[:, :3]), ("tetra", mesh.tets)]))
    read = read_tet_mesh(path)
    assert np.array_equal(read.points_mm, mesh.points_mm) and np.array_equal(read.tets, mesh.tets)
    meshio.write(tmp_path / "tri.vtu", meshio.Mesh(mesh.points_mm, [("triangle", mesh.tets[:, :3])]))
    with pytest.raises(InputError, match="no tetrahedra"):
        read_tet_mesh(tmp_path / "tri.vtu")
    with pytest.raises(InputError, match="not found"):
        read_tet_mesh(tmp_path / "missing.vtu")
    (tmp_path / "junk.vtu").write_text("not a mesh")
    with pytest.raises(InputError, match="cannot read mesh"):
        read_tet_mesh(tmp_path / "junk.vtu")
