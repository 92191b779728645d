"""The ICT-FaceKit rebuild reproduces the shared face files: fed FaceKit-style OBJs (cm, neutral + morph
targets) made from the raw deltas in blendshapes_face.npz, it writes the same neutral and expressions."""

from __future__ import annotations

import numpy as np

from worker.engine.demo.data import RECIPES, rebuild_from_facekit, split_quads
from worker.engine.geometry import load_surface


def _obj(vertices_cm: np.ndarray, faces: np.ndarray) -> str:
    lines = [f"v {x:.8f} {y:.8f} {z:.8f}" for x, y, z in vertices_cm]
    return "\n".join(lines + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]) + "\n"


def test_rebuild_matches_the_shared_files(ict_face_dir, tmp_path):
    data = np.load(ict_face_dir / "blendshapes_face.npz")
    names = [str(n) for n in data["names"]]
    neutral_cm = data["neutral_source_mm"].astype(np.float64) / 10.0
    faces = data["triangles"].astype(np.int64)
    # FaceKit's neutral holds more vertices than the face area (eyes, teeth...): add a few.
    extra = np.zeros((5, 3))
    # Three expressions cover plain sums, a fractional weight and the lip-part offset.
    recipes = {
        stem: RECIPES[stem] for stem in ("expr_01_smile", "expr_03_mouth_open_half", "expr_15_surprise")
    }
    needed = {name for recipe in recipes.values() for name in recipe} | {"jawOpen"}
    source = {"generic_neutral_mesh.obj": _obj(np.vstack([neutral_cm, extra]), faces)}
    for name in needed:
        shape = neutral_cm + data["deltas_mm"][names.index(name)].astype(np.float64) / 10.0
        source[f"{name}.obj"] = _obj(np.vstack([shape, extra]), faces)
    rebuild_from_facekit(source, tmp_path, "licence", n_polygons=len(faces), recipes=recipes)
    for stem in ["neutral", *recipes]:
        rebuilt = load_surface(tmp_path / f"{stem}.obj")
        shared = load_surface(ict_face_dir / f"{stem}.obj")
        assert np.array_equal(rebuilt.faces, shared.faces)
        # Both are written with 4 decimals; the deltas are float32, so allow a rounding step.
        assert np.max(np.abs(rebuilt.vertices_mm - shared.vertices_mm)) <= 2e-4, stem


def test_quads_split_along_the_shorter_diagonal():
    vertices = np.array([[0, 0, 0], [4, 0, 0], [4, 1, 0], [0, 1, 0], [9, 9, 0]], dtype=float)
    # Diagonal 0-2 and 1-3 have equal length here; skew vertex 2 to make 1-3 the shorter one.
    vertices[2] = [6, 1, 0]
    triangles = split_quads([[0, 1, 2, 3], [1, 4, 2]], vertices)
    assert triangles.tolist() == [[0, 1, 3], [1, 2, 3], [1, 4, 2]]
