"""The demo animatronic head: its skull depth under the skin, its links and the mechanism that moves them.

A believable head for the ICT neutral face (mm; +x subject's left, +y up, +z out of the face): the skull
lies 4–20 mm under the skin — thin over the forehead (5), nose bridge (4) and nose (6), around the eyes
(5), thick at the cheeks (16) and lips (12). Static links hold the rim (except under the chin, which rides
on the jaw), the forehead and the nose bridge. Thirteen actuators (names and order as in
docs/engine-api.md) move eleven links: each mouth corner by a pull slide and a raise lever, upper lip and
each brow by levers, cheeks by slides, the jaw by a rotation about a hinge axis, and the lower lip by a
slide carried on the jaw. `link_pose` is the exact mechanism used to generate calibration samples;
the engine only ever sees the samples (with tracking noise), as with a real head.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from worker.engine.head.actuators import Actuator

# Ranges refined from docs/engine-api.md so the head reaches the expressions' amplitude: corner pull and
# brows also move inward/down (pucker, mouth_left, brow_lower need it).
ACTUATORS = [
    Actuator("mouth_corner_left_pull", -6.0, 12.0, 0.0, "mm"),
    Actuator("mouth_corner_left_raise", -6.0, 10.0, 0.0, "mm"),
    Actuator("mouth_corner_right_pull", -6.0, 12.0, 0.0, "mm"),
    Actuator("mouth_corner_right_raise", -6.0, 10.0, 0.0, "mm"),
    Actuator("upper_lip_raise", -4.0, 6.0, 0.0, "mm"),
    Actuator("lower_lip_lower", -4.0, 8.0, 0.0, "mm"),
    Actuator("jaw_open", 0.0, 25.0, 0.0, "deg"),
    Actuator("brow_inner_left_raise", -6.0, 10.0, 0.0, "mm"),
    Actuator("brow_inner_right_raise", -6.0, 10.0, 0.0, "mm"),
    Actuator("brow_outer_left_raise", -6.0, 10.0, 0.0, "mm"),
    Actuator("brow_outer_right_raise", -6.0, 10.0, 0.0, "mm"),
    Actuator("cheek_left_raise", 0.0, 8.0, 0.0, "mm"),
    Actuator("cheek_right_raise", 0.0, 8.0, 0.0, "mm"),
]
INDEX = {a.name: i for i, a in enumerate(ACTUATORS)}

JAW_HINGE_MM = np.array([0.0, 10.0, 15.0])  # axis along x through this point (in front of the ears)
TRACKING_NOISE_MM = 0.1
# A marker's orientation comes from points ~30 mm apart tracked at 0.1 mm.
TRACKING_NOISE_RAD = TRACKING_NOISE_MM / 30.0

# (name, anchor on the face (x, y) mm, Gaussian sigma mm, skull depth mm)
THICKNESS_BASE_MM = 10.0
THICKNESS_ANCHORS = [
    ("forehead", (0.0, 80.0), 30.0, 4.5),
    ("brow_left", (30.0, 55.0), 14.0, 6.0),
    ("brow_right", (-30.0, 55.0), 14.0, 6.0),
    ("nose_bridge", (0.0, 35.0), 9.0, 2.5),
    ("nose", (0.0, 5.0), 10.0, 6.0),
    ("eye_left", (32.0, 35.0), 9.0, 5.0),
    ("eye_right", (-32.0, 35.0), 9.0, 5.0),
    ("cheek_left", (45.0, -10.0), 14.0, 19.0),
    ("cheek_right", (-45.0, -10.0), 14.0, 19.0),
    ("lips", (0.0, -35.0), 14.0, 13.0),
    ("chin", (0.0, -68.0), 14.0, 9.0),
]
THICKNESS_RANGE_MM = (4.0, 20.0)


def skull_depth_mm(vertices_mm: np.ndarray) -> np.ndarray:
    """Skin thickness (n,) mm over the face: a normalized Gaussian blend of the anchors' depths."""
    xy = vertices_mm[:, :2]
    weights, depths = [], []
    for _, anchor, sigma, depth in THICKNESS_ANCHORS:
        d2 = np.sum((xy - np.asarray(anchor)) ** 2, axis=1)
        weights.append(np.exp(-d2 / (2.0 * sigma ** 2)))
        depths.append(depth)
    w = np.array(weights)
    # The base depth fills in where no anchor has weight (jaw sides, temples).
    blend = (THICKNESS_BASE_MM * 0.2 + w.T @ np.array(depths)) / (0.2 + w.sum(axis=0))
    return np.clip(blend, *THICKNESS_RANGE_MM)


@dataclass(frozen=True)
class LinkDesign:
    """A link of the demo head: region = scan vertices within radius_mm of anchor (3D), or a band; the
    pose origin is the anchor pushed to the skull (set when the bundle is built)."""

    name: str
    kind: str
    anchor_mm: tuple[float, float, float]
    radius_mm: float
    actuators: tuple[str, ...] = ()


MOVING_LINKS = [
    LinkDesign("mouth_corner_left", "moving", (25.3, -35.6, 101.5), 7.0,
               ("mouth_corner_left_pull", "mouth_corner_left_raise")),
    LinkDesign("mouth_corner_right", "moving", (-25.3, -35.6, 101.5), 7.0,
               ("mouth_corner_right_pull", "mouth_corner_right_raise")),
    LinkDesign("upper_lip", "moving", (0.0, -26.0, 117.5), 9.0, ("upper_lip_raise",)),
    LinkDesign("lower_lip", "moving", (0.0, -45.5, 114.0), 9.0, ("lower_lip_lower", "jaw_open")),
    LinkDesign("jaw", "moving", (0.0, -72.0, 102.0), 22.0, ("jaw_open",)),
    LinkDesign("brow_inner_left", "moving", (16.0, 60.0, 106.0), 8.0, ("brow_inner_left_raise",)),
    LinkDesign("brow_inner_right", "moving", (-16.0, 60.0, 106.0), 8.0, ("brow_inner_right_raise",)),
    LinkDesign("brow_outer_left", "moving", (42.0, 61.0, 95.0), 8.0, ("brow_outer_left_raise",)),
    LinkDesign("brow_outer_right", "moving", (-42.0, 61.0, 95.0), 8.0, ("brow_outer_right_raise",)),
    LinkDesign("cheek_left", "moving", (42.0, 0.0, 92.0), 10.0, ("cheek_left_raise",)),
    LinkDesign("cheek_right", "moving", (-42.0, 0.0, 92.0), 10.0, ("cheek_right_raise",)),
]
STATIC_LINKS = [
    LinkDesign("forehead", "static", (0.0, 88.0, 100.0), 16.0),
    LinkDesign("nose_bridge", "static", (0.0, 37.0, 107.0), 6.0),
]
RIM_BAND_MM = 6.0  # scan vertices this close to the outer boundary loop form the rim link
RIM_FREE_BELOW_Y_MM = -45.0  # ... except under the chin, where the rim moves with the jaw


def _arc(length_mm: float, lever_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """A lever of `lever_mm` pivoting about an x axis behind its tip, moving the tip `length_mm` up:
    (translation, rotation vector)."""
    theta = length_mm / lever_mm
    translation = np.array([0.0, lever_mm * np.sin(theta), -lever_mm * (1.0 - np.cos(theta))])
    return translation, np.array([-theta, 0.0, 0.0])


def _jaw(angle_deg: float, origin_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rotation = Rotation.from_rotvec([np.radians(angle_deg), 0.0, 0.0])
    translation = rotation.apply(origin_mm - JAW_HINGE_MM) + JAW_HINGE_MM - origin_mm
    return translation, rotation.as_rotvec()


def link_pose(name: str, actuation: np.ndarray, origin_mm: np.ndarray) -> np.ndarray:
    """Exact pose (6,) of a moving link (translation mm of its origin, rotation vector rad)."""
    u = np.asarray(actuation, dtype=np.float64)
    t, r = np.zeros(3), np.zeros(3)
    if name.startswith("mouth_corner_"):
        side = "left" if name.endswith("left") else "right"
        sign = 1.0 if side == "left" else -1.0
        pull = u[INDEX[f"mouth_corner_{side}_pull"]]
        direction = np.array([sign * 0.8, 0.15, -0.58])
        t, r = _arc(u[INDEX[f"mouth_corner_{side}_raise"]], 35.0)
        t = t + pull * direction / np.linalg.norm(direction)
        r = r + np.array([0.0, 0.0, sign * 0.004 * pull])
    elif name == "upper_lip":
        t, r = _arc(u[INDEX["upper_lip_raise"]], 30.0)
    elif name == "jaw":
        t, r = _jaw(u[INDEX["jaw_open"]], origin_mm)
    elif name == "lower_lip":
        slide = u[INDEX["lower_lip_lower"]] * np.array([0.0, -0.98, 0.2])
        t, r = _jaw(u[INDEX["jaw_open"]], origin_mm + slide)
        t = t + slide
    elif name.startswith("brow_"):
        t, r = _arc(u[INDEX[f"{name}_raise"]], 50.0)
    elif name.startswith("cheek_"):
        t = u[INDEX[f"{name}_raise"]] * np.array([0.0, 0.86, 0.5])
    else:
        raise KeyError(name)
    return np.concatenate([t, r])


def calibration_samples(origins_mm: dict[str, np.ndarray], count: int, seed: int = 0
                        ) -> tuple[np.ndarray, np.ndarray]:
    """`count` tracked samples: actuations (N, 13) — the rest pose, each actuator alone at its limits,
    then uniform random combinations — and noisy poses (N, L, 6) in MOVING_LINKS order."""
    rng = np.random.default_rng(seed)
    low = np.array([a.min for a in ACTUATORS])
    high = np.array([a.max for a in ACTUATORS])
    rest = np.array([a.rest for a in ACTUATORS])
    rows = [rest]
    for k in range(len(ACTUATORS)):
        for value in (low[k], high[k]):
            row = rest.copy()
            row[k] = value
            rows.append(row)
    rows += list(rng.uniform(low, high, size=(max(count - len(rows), 0), len(ACTUATORS))))
    actuations = np.array(rows[:count])
    poses = np.array([[link_pose(link.name, row, origins_mm[link.name]) for link in MOVING_LINKS]
                      for row in actuations])
    poses[:, :, :3] += rng.normal(0.0, TRACKING_NOISE_MM, poses[:, :, :3].shape)
    poses[:, :, 3:] += rng.normal(0.0, TRACKING_NOISE_RAD, poses[:, :, 3:].shape)
    return actuations, poses


def _hand(**values: float) -> list[float]:
    row = [a.rest for a in ACTUATORS]
    for name, value in values.items():
        row[INDEX[name]] = value
    return row


# Hand-set actuation per demo expression (file stem -> values), chosen by eye from the recipes.
HAND_SET = {
    "expr_01_smile": _hand(mouth_corner_left_pull=8, mouth_corner_left_raise=8, mouth_corner_right_pull=8,
                           mouth_corner_right_raise=8, cheek_left_raise=4, cheek_right_raise=4),
    "expr_02_jaw_open": _hand(jaw_open=20, lower_lip_lower=2),
    "expr_03_mouth_open_half": _hand(jaw_open=10, lower_lip_lower=1),
    "expr_04_brow_raise": _hand(brow_inner_left_raise=9, brow_inner_right_raise=9,
                                brow_outer_left_raise=9, brow_outer_right_raise=9),
    "expr_05_brow_lower": _hand(brow_inner_left_raise=-5, brow_inner_right_raise=-5,
                                brow_outer_left_raise=-3, brow_outer_right_raise=-3),
    "expr_06_pucker": _hand(mouth_corner_left_pull=-5, mouth_corner_right_pull=-5, upper_lip_raise=1,
                            lower_lip_lower=-2),
    "expr_07_lip_funnel": _hand(mouth_corner_left_pull=-4, mouth_corner_right_pull=-4, upper_lip_raise=3,
                                lower_lip_lower=3, jaw_open=3),
    "expr_08_frown": _hand(mouth_corner_left_raise=-5, mouth_corner_right_raise=-5,
                           mouth_corner_left_pull=1, mouth_corner_right_pull=1),
    "expr_09_nose_sneer": _hand(upper_lip_raise=4, cheek_left_raise=4, cheek_right_raise=4),
    "expr_10_cheek_puff": _hand(cheek_left_raise=7, cheek_right_raise=7, mouth_corner_left_pull=1,
                                mouth_corner_right_pull=1),
    "expr_11_eye_blink": _hand(brow_inner_left_raise=-2, brow_inner_right_raise=-2,
                               brow_outer_left_raise=-2, brow_outer_right_raise=-2),
    "expr_12_smile_left": _hand(mouth_corner_left_pull=8, mouth_corner_left_raise=8, cheek_left_raise=4),
    "expr_13_lip_stretch": _hand(mouth_corner_left_pull=9, mouth_corner_right_pull=9,
                                 mouth_corner_left_raise=-2, mouth_corner_right_raise=-2, jaw_open=3,
                                 lower_lip_lower=2),
    "expr_14_mouth_left": _hand(mouth_corner_left_pull=8, mouth_corner_right_pull=-6, upper_lip_raise=0.5),
    "expr_15_surprise": _hand(jaw_open=7, brow_inner_left_raise=9, brow_inner_right_raise=9,
                              brow_outer_left_raise=9, brow_outer_right_raise=9),
}
