"""Shell closing, tetrahedralization, tags, quality and the embedding S on a spherical cap skin whose
volume and surfaces are known in closed form."""

from __future__ import annotations

import os

import numpy as np
import pytest
import trimesh

from worker.engine.geometry import (
    INNER,
    OUTER,
    RIM,
    Surface,
    build_shell,
    embed_points,
    min_dihedral_angles_deg,
    quality_report,
    tetrahedralize_shell,
)

R_MM, T_MM, CAP_DEG = 50.0, 8.0, 50.0


def cap_surface() -> Surface:
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=R_MM)
    vertices, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    keep = vertices[faces].mean(axis=1)[:, 2] > R_MM * np.cos(np.radians(CAP_DEG))
    used = np.unique(faces[keep])
    remap = np.full(len(vertices), -1)
    remap[used] = np.arange(len(used))
    return Surface(vertices[used], remap[faces[keep]])


@pytest.fixture(scope="module")
def cap_shell():
    outer = cap_surface()
    inner = outer.vertices_mm * (R_MM - T_MM) / R_MM  # exact radial offset
    return outer, build_shell(outer, inner)


@pytest.fixture(scope="module")
def cap_mesh(cap_shell, tmp_path_factory):
    _, shell = cap_shell
    before = set(os.listdir("."))
    mesh = tetrahedralize_shell(shell, target_edge_mm=6.0, epsilon_rel=2e-3)
    assert set(os.listdir(".")) == before, "fTetWild wrote into the working directory"
    return mesh


def test_shell_is_closed_and_encloses_the_cap_volume(cap_shell):
    outer, shell = cap_shell
    directed = shell.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    as_set = {tuple(e) for e in directed.tolist()}
    assert len(as_set) == len(directed)  # no edge twice in one direction
    assert all((b, a) in as_set for a, b in as_set)  # every edge has its opposite: watertight
    assert shell.crossing_pairs == 0 and shell.folded_triangles == 0
    assert set(np.unique(shell.labels)) == {OUTER, INNER, RIM}
    # The polyhedral cap is slightly smaller than the spherical one: compare with the same facets'
    # cone volumes (apex at the centre), outer minus inner.
    tri = outer.vertices_mm[outer.faces]
    cones = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    expected = cones * (1.0 - ((R_MM - T_MM) / R_MM) ** 3)
    assert shell.enclosed_volume_mm3() == pytest.approx(expected, rel=1e-9)
    smooth = 2 * np.pi / 3 * (1 - np.cos(np.radians(CAP_DEG))) * (R_MM**3 - (R_MM - T_MM) ** 3)
    assert shell.enclosed_volume_mm3() == pytest.approx(smooth, rel=0.03)


def test_tet_mesh_fills_the_shell_with_good_tets(cap_shell, cap_mesh):
    outer, shell = cap_shell
    report = quality_report(cap_mesh, outer.vertices_mm, outer.faces)
    assert report["inverted_tets"] == 0 and report["degenerate_tets"] == 0
    assert report["min_dihedral_deg"] > 5.0
    assert report["volume_mm3"] == pytest.approx(shell.enclosed_volume_mm3(), rel=0.01)
    assert report["hausdorff_mm"] < 1.0


def test_tags_lie_on_the_right_surfaces(cap_mesh):
    radius = np.linalg.norm(cap_mesh.points_mm, axis=1)
    # Tolerances: fTetWild's envelope (2e-3 of the ~80 mm diagonal) plus facet sag of the icosphere.
    assert np.all(np.abs(radius[cap_mesh.outer] - R_MM) < 0.6)
    assert np.all(np.abs(radius[cap_mesh.inner] - (R_MM - T_MM)) < 0.6)
    polar = np.degrees(np.arccos(cap_mesh.points_mm[cap_mesh.rim, 2] / radius[cap_mesh.rim]))
    assert np.all(polar > CAP_DEG - 5.0)
    interior = ~(cap_mesh.outer | cap_mesh.inner | cap_mesh.rim)
    assert np.all((radius[interior] > R_MM - T_MM) & (radius[interior] < R_MM))


def test_embedding_is_exact_at_rest_and_for_affine_motion(cap_shell, cap_mesh):
    outer, _ = cap_shell
    embedding = embed_points(cap_mesh.points_mm, cap_mesh.tets, outer.vertices_mm)
    assert embedding.rest_error_mm.max() < 1e-9
    assert np.allclose(embedding.S.sum(axis=1), 1.0)
    # Linear elements reproduce affine fields exactly, so S maps an affine motion of the nodes to the
    # same affine motion of the scan points.
    A = np.array([[1.1, 0.2, 0.0], [-0.1, 0.9, 0.05], [0.0, 0.3, 1.2]])
    b = np.array([3.0, -2.0, 1.0])
    moved = embedding.apply(cap_mesh.points_mm @ A.T + b)
    assert np.allclose(moved, outer.vertices_mm @ A.T + b, atol=1e-8)


def test_meshing_is_reproducible_and_the_seed_picks_the_mesh(cap_shell, cap_mesh):
    # fTetWild seeds its triangle-insertion shuffle from std::random_device: unseeded, every run of this
    # cap gave another mesh. With the seeded library preloaded, the same seed gives the same mesh to
    # the bit, whatever the thread count, and another seed an independent one.
    _, shell = cap_shell
    assert cap_mesh.info["deterministic"] and cap_mesh.info["seed"] == 0
    for threads in (0, 1):
        again = tetrahedralize_shell(shell, target_edge_mm=6.0, epsilon_rel=2e-3, num_threads=threads)
        np.testing.assert_array_equal(again.points_mm, cap_mesh.points_mm)
        np.testing.assert_array_equal(again.tets, cap_mesh.tets)
    other = tetrahedralize_shell(shell, target_edge_mm=6.0, epsilon_rel=2e-3, seed=1)
    assert other.info["deterministic"] and other.info["seed"] == 1
    assert other.points_mm.shape != cap_mesh.points_mm.shape or not np.array_equal(
        other.points_mm, cap_mesh.points_mm
    )


def test_debris_joined_only_at_an_edge_or_point_is_dropped():
    from worker.engine.geometry.tetmesh import without_debris

    # Two big tets sharing a face, a tiny one touching them along an edge, another at a point only.
    points = np.array(
        [
            [0, 0, 0],
            [10, 0, 0],
            [0, 10, 0],
            [0, 0, 10],
            [10, 10, 10],
            [0.1, 0.1, 0.1],
            [0.1, 0.2, 0.1],
            [0.2, 0.3, 0.1],
            [-0.1, -0.1, -0.1],
            [-0.2, 0.0, 0.0],
            [0.0, -0.2, 0.0],
        ],
        dtype=float,
    )
    body = np.array([[0, 1, 2, 3], [1, 2, 3, 4]])
    edge_touching = np.array([[0, 1, 5, 6]])
    point_touching = np.array([[0, 8, 9, 10]])
    kept, dropped = without_debris(points, np.vstack([body, edge_touching, point_touching]))
    assert dropped == 2 and kept.tolist() == body.tolist()
    # A second piece of real size is no debris: it stays, and the mesh is refused downstream.
    far = np.array([[20, 0, 0], [30, 0, 0], [20, 10, 0], [20, 0, 10]], dtype=float)
    kept, dropped = without_debris(np.vstack([points[:5], far]), np.vstack([body, [[5, 6, 7, 8]]]))
    assert dropped == 0 and len(kept) == 3


def test_dihedral_angles_of_known_tets():
    regular = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float)
    corner = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    tets = np.array([[0, 1, 2, 3]])
    assert min_dihedral_angles_deg(regular, tets)[0] == pytest.approx(np.degrees(np.arccos(1 / 3)))
    assert min_dihedral_angles_deg(corner, tets)[0] == pytest.approx(np.degrees(np.arccos(1 / np.sqrt(3))))


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has stopped
    except (FileNotFoundError, ProcessLookupError):
        return False


def test_ftetwild_dies_with_its_parent():
    # A worker killed with SIGKILL mid-mesh must not leave fTetWild computing for minutes.
    import signal
    import subprocess
    import sys
    import time

    script = (
        "from tests.engine.geometry.test_shell_and_mesh import cap_surface, R_MM, T_MM\n"
        "from worker.engine.geometry import build_shell, tetrahedralize_shell\n"
        "outer = cap_surface()\n"
        "shell = build_shell(outer, outer.vertices_mm * (R_MM - T_MM) / R_MM)\n"
        "tetrahedralize_shell(shell, target_edge_mm=0.4)\n"  # minutes of fTetWild
    )
    parent = subprocess.Popen([sys.executable, "-c", script], cwd=os.getcwd())
    child, deadline = None, time.monotonic() + 60
    while child is None and time.monotonic() < deadline and parent.poll() is None:
        with open(f"/proc/{parent.pid}/task/{parent.pid}/children") as handle:
            pids = handle.read().split()
        child = int(pids[0]) if pids else None
        time.sleep(0.2)
    assert child is not None, "fTetWild's process never started"
    time.sleep(1.0)  # into fTetWild itself
    parent.kill()
    parent.wait()
    deadline = time.monotonic() + 5
    while _running(child) and time.monotonic() < deadline:
        time.sleep(0.1)
    survived = _running(child)
    if survived:
        os.kill(child, signal.SIGKILL)
    assert not survived, "fTetWild kept running after its parent was killed"
