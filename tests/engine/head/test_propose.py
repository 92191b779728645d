"""`head propose` on a face whose expressions a known head made: it must find that head's anchors (within
5 mm) and their motion directions (within 10°), write a head the bundle reader accepts, and refuse bad
input with one line and exit 2.

The known head: four anchors on a spherical cap (a face-sized patch, 2 mm grid), each moved rigidly by
one actuator (a jaw-like rotation about a hinge 60 mm behind, two slides, a brow lever), the skin around
each blending smoothly into the static surroundings; six expressions are combinations of the actuators.
A second head drives both mouth corners from one actuator: the aid must couple them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from worker.cli.main import main
from worker.engine.bundle import check_bundle, load_bundle
from worker.engine.geometry import save_surface
from worker.engine.head.propose import propose_head

SPHERE_RADIUS_MM = 120.0
RIGID_RADIUS_MM = 8.0  # each anchor's region moves rigidly out to here ...
BLEND_RADIUS_MM = 20.0  # ... and blends into the still skin by here


def _cap() -> tuple[np.ndarray, np.ndarray]:
    """A 121 x 121 mm spherical cap at 2 mm spacing: vertices (3721, 3) mm, faces (7200, 3), normals +z."""
    grid = np.linspace(-60.0, 60.0, 61)
    x, y = np.meshgrid(grid, grid, indexing="xy")
    z = np.sqrt(SPHERE_RADIUS_MM**2 - x**2 - y**2)
    vertices = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    faces = []
    for row in range(60):
        for column in range(60):
            a = row * 61 + column
            faces += [[a, a + 1, a + 62], [a, a + 62, a + 61]]
    return vertices, np.array(faces)


def _on_cap(x: float, y: float) -> np.ndarray:
    return np.array([x, y, np.sqrt(SPHERE_RADIUS_MM**2 - x**2 - y**2)])


def _rotation_about(axis: np.ndarray, point_mm: np.ndarray, angle_rad: float) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, :3] = Rotation.from_rotvec(angle_rad * np.asarray(axis) / np.linalg.norm(axis)).as_matrix()
    matrix[:3, 3] = point_mm - matrix[:3, :3] @ point_mm
    return matrix


def _slide(direction: np.ndarray, length_mm: float) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, 3] = length_mm * np.asarray(direction) / np.linalg.norm(direction)
    return matrix


JAW_CENTRE = _on_cap(0.0, -45.0)
HINGE_MM = np.array([0.0, -10.0, JAW_CENTRE[2] - 60.0])
BROW_PIVOT_MM = _on_cap(-30.0, 30.0) - np.array([0.0, 0.0, 50.0])
CORNER_LEFT, CORNER_RIGHT = _on_cap(35.0, -15.0), _on_cap(-35.0, -15.0)


def _jaw(u: float) -> np.ndarray:
    return _rotation_about([1.0, 0.0, 0.0], HINGE_MM, np.radians(u))


def _brow(u: float) -> np.ndarray:
    return _rotation_about([-1.0, 0.0, 0.0], BROW_PIVOT_MM, u / 50.0)


# name: (anchor centre, its motion (4x4) for a value of its actuator, index of that actuator)
KNOWN = {
    "jaw": (JAW_CENTRE, _jaw, 0),
    "corner": (CORNER_LEFT, lambda u: _slide([0.8, 0.3, -0.5], u), 1),
    "brow": (_on_cap(-30.0, 30.0), _brow, 2),
    "cheek": (_on_cap(30.0, 35.0), lambda u: _slide([0.0, 0.86, 0.5], u), 3),
}
# Actuator values (jaw deg, corner mm, brow mm, cheek mm) of the six expressions.
EXPRESSIONS = {
    "open": (15.0, 0.0, 0.0, 0.0),
    "pull": (0.0, 8.0, 0.0, 0.0),
    "lift": (0.0, 0.0, 6.0, 5.0),
    "talk": (8.0, -4.0, 0.0, 0.0),
    "sneer": (0.0, 5.0, -4.0, 6.0),
    "all": (10.0, 6.0, 5.0, -3.0),
}
# One motor, two anchors: a smile actuator pulls both mouth corners (mirrored slides).
COUPLED = {
    "jaw": (JAW_CENTRE, _jaw, 0),
    "corner_left": (CORNER_LEFT, lambda u: _slide([0.8, 0.3, -0.5], u), 1),
    "corner_right": (CORNER_RIGHT, lambda u: _slide([-0.8, 0.3, -0.5], u), 1),
    "brow": (_on_cap(-30.0, 30.0), _brow, 2),
}
COUPLED_EXPRESSIONS = {
    "open": (15.0, 0.0, 0.0),
    "smile": (0.0, 8.0, 0.0),
    "lift": (0.0, 0.0, 6.0),
    "talk": (8.0, -4.0, 0.0),
    "sneer": (0.0, 5.0, -4.0),
    "all": (10.0, 6.0, 5.0),
}


def _known_velocity(known: dict, name: str) -> np.ndarray:
    """Unit direction in which the known anchor's centre moves as its actuator starts to move."""
    centre, motion, _ = known[name]
    matrix = motion(1e-3)
    velocity = matrix[:3, :3] @ centre + matrix[:3, 3] - centre
    return velocity / np.linalg.norm(velocity)


def _expression(vertices: np.ndarray, known: dict, values: tuple[float, ...]) -> np.ndarray:
    """Each known anchor's region moved rigidly, blended (smoothstep in distance) into the still skin."""
    moved = vertices.copy()
    for centre, motion, actuator in known.values():
        distance = np.linalg.norm(vertices - centre, axis=1)
        s = np.clip((BLEND_RADIUS_MM - distance) / (BLEND_RADIUS_MM - RIGID_RADIUS_MM), 0.0, 1.0)
        weight = s * s * (3.0 - 2.0 * s)
        matrix = motion(values[actuator])
        moved += weight[:, None] * (vertices @ matrix[:3, :3].T + matrix[:3, 3] - vertices)
    return moved


def _write_face(folder: Path, known: dict, expressions: dict) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    vertices, faces = _cap()
    save_surface(folder / "neutral.obj", vertices, faces)
    for index, (name, values) in enumerate(expressions.items(), start=1):
        save_surface(folder / f"expr_{index:02d}_{name}.obj", _expression(vertices, known, values), faces)
    return folder


@pytest.fixture(scope="module")
def known_face(tmp_path_factory) -> Path:
    return _write_face(tmp_path_factory.mktemp("known_face"), KNOWN, EXPRESSIONS)


@pytest.fixture(scope="module")
def proposal(known_face, tmp_path_factory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("proposed")
    summary = propose_head(known_face, out, expressions=None, n_actuators=4)
    return summary, out


def _nearest_link(summary: dict, point_mm: np.ndarray) -> dict:
    origins = np.array([link["origin_mm"] for link in summary["links"]])
    return summary["links"][int(np.argmin(np.linalg.norm(origins - point_mm, axis=1)))]


def _recovery(summary: dict, known: dict) -> dict[str, tuple[float, float]]:
    """Per known anchor: (distance mm to the nearest proposed anchor, angle deg between its motion and
    that anchor's nearest actuator motion)."""
    found = {}
    for name, (centre, _, _) in known.items():
        link = _nearest_link(summary, centre)
        angles = []
        for motion in link["motions"]:
            direction = np.asarray(motion["anchor_motion_per_unit_mm"])
            cosine = abs(direction @ _known_velocity(known, name)) / np.linalg.norm(direction)
            angles.append(np.degrees(np.arccos(min(cosine, 1.0))))
        found[name] = (float(np.linalg.norm(np.array(link["origin_mm"]) - centre)), float(min(angles)))
    return found


def test_propose_recovers_the_known_layout(proposal):
    summary, _ = proposal
    assert len(summary["actuators"]) == 4
    found = _recovery(summary, KNOWN)
    print({name: (round(d, 2), round(a, 2)) for name, (d, a) in found.items()})
    nearest = {_nearest_link(summary, centre)["name"] for centre, _, _ in KNOWN.values()}
    assert len(nearest) == 4, "each known anchor has a proposed anchor of its own"
    for name, (distance_mm, angle_deg) in found.items():
        assert distance_mm < 5.0, (name, distance_mm)
        assert angle_deg < 10.0, (name, angle_deg)
    for name, reach in summary["reach"]["per_expression"].items():
        assert reach > 0.8, (name, reach)


def test_proposed_actuators_follow_the_known_ones(proposal):
    """Across the expressions, each proposed actuator's values are proportional to one known actuator's,
    a different one for each."""
    summary, _ = proposal
    known = np.array(list(EXPRESSIONS.values()))
    matched = set()
    for actuator in summary["actuators"]:
        values = np.array([actuator["expression_values"][name] for name in EXPRESSIONS])
        correlation = [abs(np.corrcoef(values, known[:, k])[0, 1]) for k in range(4)]
        assert max(correlation) > 0.98, (actuator["name"], correlation)
        matched.add(int(np.argmax(correlation)))
    assert len(matched) == 4


def test_one_actuator_driving_two_anchors_is_found_as_one(tmp_path):
    face = _write_face(tmp_path / "face", COUPLED, COUPLED_EXPRESSIONS)
    summary = propose_head(face, tmp_path / "out", n_actuators=3)
    assert len(summary["actuators"]) == 3
    found = _recovery(summary, COUPLED)
    print({name: (round(d, 2), round(a, 2)) for name, (d, a) in found.items()})
    for name, (distance_mm, angle_deg) in found.items():
        assert distance_mm < 5.0 and angle_deg < 10.0, (name, distance_mm, angle_deg)
    left, right = (_nearest_link(summary, centre) for centre in (CORNER_LEFT, CORNER_RIGHT))
    assert left["name"] != right["name"]
    assert [m["actuator"] for m in left["motions"]] == [m["actuator"] for m in right["motions"]], (
        "both corners hang on the one smile actuator"
    )
    assert len(left["motions"]) == 1


def test_proposed_head_is_a_bundle_the_reader_accepts(proposal):
    summary, out = proposal
    bundle = load_bundle(out)
    assert [a.name for a in bundle.actuators] == [a["name"] for a in summary["actuators"]]
    assert len(bundle.moving_links) == len(summary["links"]) and len(bundle.targets) == len(EXPRESSIONS)
    for target in bundle.targets:
        assert target.actuation is not None
    checked = check_bundle(out)
    # Slides are fitted exactly; the jaw's arc (a 16.5° range) to a quadratic, as a real lever's is.
    assert checked["calibration"]["fit_residual"]["translation_max_mm"] < 0.1
    assert all(checked["links"][link.name]["nodes"] > 0 for link in bundle.links)
    data = json.loads((out / "proposal.json").read_text())
    assert set(data["reach"]["per_expression"]) == set(EXPRESSIONS)
    assert (out / "anchors.png").stat().st_size > 10_000
    with (out / "candidates.csv").open() as handle:
        assert sum(1 for _ in handle) == summary["candidates"] + 1


def test_a_proposed_bundle_is_input_too_even_with_the_output_inside_it(proposal):
    summary, out = proposal
    again = propose_head(out, out / "again", n_actuators=4)
    assert again["reach"]["per_expression"] == summary["reach"]["per_expression"]
    assert load_bundle(out / "again").targets and not (out / "again" / "again").exists()


def test_bad_input_is_one_line_and_exit_2(known_face, tmp_path, capsys):
    assert (
        main(
            [
                "head",
                "propose",
                str(known_face),
                "--expressions",
                "open,nope",
                "--actuators",
                "4",
                "--out",
                str(tmp_path / "a"),
            ]
        )
        == 2
    )
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "nope" in error, error
    assert (
        main(["head", "propose", str(tmp_path / "missing"), "--actuators", "4", "--out", str(tmp_path / "b")])
        == 2
    )
    assert main(["head", "propose", str(known_face), "--actuators", "0", "--out", str(tmp_path / "c")]) == 2
    assert main(["head", "propose", str(known_face), "--pad-radius", "9", "--out", str(tmp_path / "d")]) == 2
    assert main(["head", "propose", str(known_face), "--out", str(known_face)]) == 2
    assert capsys.readouterr().err.count("\n") == 4


def test_on_the_demo_bundle_it_proposes_a_believable_head(demo_bundle, tmp_path):
    """The ICT face's 15 expressions through the demo bundle: 16 actuators reach most of the motion, the
    chin's anchors open the mouth (down and back), the brows' rise, each eyelid gets an anchor that
    closes it, and the result (the demo's skull, the proposed head) passes the bundle check."""
    summary = propose_head(demo_bundle, tmp_path / "p", n_actuators=16)
    reach = summary["reach"]
    print({name: round(value, 3) for name, value in reach["per_expression"].items()})
    assert len(summary["actuators"]) == 16 and reach["overall"] > 0.8 and reach["mean"] > 0.65
    assert min(reach["per_expression"].values()) > 0.4
    values = {a["name"]: a["expression_values"] for a in summary["actuators"]}
    # (origin mm, travel mm of the origin in each expression) per anchor motion
    moves = [
        (
            np.array(link["origin_mm"]),
            {
                name: np.array(m["anchor_motion_per_unit_mm"]) * value
                for name, value in values[m["actuator"]].items()
            },
        )
        for link in summary["links"]
        for m in link["motions"]
    ]
    chin = [t["jaw_open"] for origin, t in moves if origin[1] < -55.0 and abs(origin[0]) < 20.0]
    assert chin and all(t[1] < -5.0 and t[2] < 0.0 for t in chin if np.linalg.norm(t) > 5.0)
    assert max(t["brow_raise"][1] for origin, t in moves if origin[1] > 50.0) > 3.0
    lids = {np.sign(origin[0]) for origin, t in moves if 30.0 < origin[1] < 48.0 and t["eye_blink"][1] < -2.0}
    assert lids == {-1.0, 1.0}, "an anchor closes each eyelid"
    check_bundle(tmp_path / "p")
