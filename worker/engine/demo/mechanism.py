"""The demo animatronic head: its skull depth under the skin, its anchor pads and the mechanism moving them.

A believable head for the ICT neutral face (mm; +x subject's left, +y up, +z out of the face): the skull
lies 4–20 mm under the skin — thin over the forehead (5), nose bridge (4) and nose (6), around the eyes
(5), thick at the cheeks (16) and lips (12).

The layout follows `facecloning head propose` on the ICT face (docs/head-layout.md): the skin is glued
to the mechanism at small pads where the expressions move it (mouth corners, upper and lower lip, chin,
brows, cheeks, eyelids, the puffed cheeks) and is free between them; the rim is glued to the skull
where the expressions leave it still, and rides on the jaw under the chin. Eighteen actuators: the
thirteen of docs/engine-api.md (names and order shared with the gateway's register map) and five more
(eyelids, cheek puffers, a sideways upper lip). Each pad actuator is a screw joint (a lever about a fixed
axis or a slide): the pad's principal rigid motion in the face data (`head.pads`), one unit moving the
pad 1 mm RMS. The jaw is one rigid body carrying the chin pad, the lower lip's actuator and the rim
under the chin: it turns about a hinge axis in front of the ears and slides along with the angle, as a
human jaw's condyle translates forward-down while the mouth opens; angle and slide are fitted to the
face's jaw_open. `DemoHead.link_pose` is the exact mechanism that generates the calibration samples;
the engine only ever sees the samples (with tracking noise), as with a real head.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from worker.engine.head.actuators import Actuator
from worker.engine.head.mapping import pose_to_twist, twist_to_pose
from worker.engine.head.pads import FaceMotion, principal_directions, twist_jacobian, weighted_kabsch

# Ranges cover what the face's expressions ask of each actuator (`DemoHead.expression_actuation`, printed
# by the demo test) with margin; the first thirteen contain the documented ranges of docs/engine-api.md.
ACTUATORS = [
    Actuator("mouth_corner_left_pull", -14.0, 14.0, 0.0, "mm"),
    Actuator("mouth_corner_left_raise", -14.0, 10.0, 0.0, "mm"),
    Actuator("mouth_corner_right_pull", -18.0, 14.0, 0.0, "mm"),
    Actuator("mouth_corner_right_raise", -13.0, 11.0, 0.0, "mm"),
    Actuator("upper_lip_raise", -4.0, 10.0, 0.0, "mm"),
    Actuator("lower_lip_lower", -11.0, 8.0, 0.0, "mm"),
    Actuator("jaw_open", 0.0, 25.0, 0.0, "deg"),
    Actuator("brow_inner_left_raise", -6.0, 13.0, 0.0, "mm"),
    Actuator("brow_inner_right_raise", -6.0, 13.0, 0.0, "mm"),
    Actuator("brow_outer_left_raise", -6.0, 11.0, 0.0, "mm"),
    Actuator("brow_outer_right_raise", -6.0, 11.0, 0.0, "mm"),
    Actuator("cheek_left_raise", -4.0, 12.0, 0.0, "mm"),
    Actuator("cheek_right_raise", -4.0, 12.0, 0.0, "mm"),
    Actuator("eyelid_left_close", -5.0, 6.0, 0.0, "mm"),
    Actuator("eyelid_right_close", -5.0, 6.0, 0.0, "mm"),
    Actuator("cheek_left_puff", -11.0, 14.0, 0.0, "mm"),
    Actuator("cheek_right_puff", -11.0, 14.0, 0.0, "mm"),
    Actuator("upper_lip_sideways", -2.0, 17.0, 0.0, "mm"),
]
INDEX = {a.name: i for i, a in enumerate(ACTUATORS)}

# Pads 9 mm in radius along the skin (18 mm across, the size of a glued anchor on a real head). Measured
# on the test mesh (7.5 mm edge, 10,402 tets): each pad holds 4-7 inner-surface nodes (the lower lip 2:
# the shell trims the head surface back along the mouth slit), so a pad is a patch, not one node whose
# neighbourhood changes with every mesh; at 8 mm three pads held 2-3 nodes and the lower lip 1.
PAD_RADIUS_MM = 9.0
# The least distance between two pads' scan vertices. The lower cheek's and the jaw's side pads came
# within 4.0 mm (one scan edge there): on a mesh refined at the links, the skin between them is one
# element wide, and frown, which lowers the one and not the other, crushed it (no equilibrium).
PAD_GAP_MM = 6.0
JAW_HINGE_MM = np.array([0.0, 10.0, 15.0])  # axis along x through this point (in front of the ears)
JAW_ACTUATOR = "jaw_open"
TRACKING_NOISE_MM = 0.1
# A marker's orientation comes from points ~30 mm apart tracked at 0.1 mm.
TRACKING_NOISE_RAD = TRACKING_NOISE_MM / 30.0
RIM_BAND_MM = 6.0  # scan vertices this close to the outer boundary loop are the rim, glued to the skull
RIM_STILL_MM = 2.0  # where no expression moves them this much (under the chin jaw_open moves it 12 mm)

# Expressions left out of the design set (`design.poses`): with this head and skin their fitted error
# does not end below the neutral face's (docs/head-layout.md, "The demo head"): the blink folds a lid a
# few mm tall that a 7.5-9 mm pad and mesh cannot follow; the frown's and the stretch's corner motions
# are those of a mouth whose corners are linked to the cheeks for the smile.
LEFT_OUT_OF_DESIGN_SET = ("frown", "eye_blink", "lip_stretch")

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
        weights.append(np.exp(-d2 / (2.0 * sigma**2)))
        depths.append(depth)
    w = np.array(weights)
    # The base depth fills in where no anchor has weight (jaw sides, temples).
    blend = (THICKNESS_BASE_MM * 0.2 + w.T @ np.array(depths)) / (0.2 + w.sum(axis=0))
    return np.clip(blend, *THICKNESS_RANGE_MM)


@dataclass(frozen=True)
class Drive:
    """One actuator's drive of a pad: the pad's principal rigid motion number `direction` (0 or 1) over
    the `expressions` (None: all), signed so that its translation points along `sign_mm` (a pull away
    from the mouth, a raise up, a closing eyelid down, a puff out)."""

    actuator: str
    direction: int
    sign_mm: tuple[float, float, float]
    expressions: tuple[str, ...] | None = None


@dataclass(frozen=True)
class PadDesign:
    """An anchor pad: the scan vertices within PAD_RADIUS_MM along the skin of the vertex nearest
    anchor_mm; carried on the jaw or on the skull; driven by its own drives or, as a follower, by the
    actuators it follows."""

    name: str
    anchor_mm: tuple[float, float, float]
    on_jaw: bool = False
    drives: tuple[Drive, ...] = ()
    follows: tuple[str, ...] = ()  # actuators that carry it through a linkage (see DemoHead._follower)


UP, DOWN, OUT = (0.0, 1.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0)
# Anchor positions from `facecloning head propose ../shared/data/ict-face --actuators 18 --pad-radius 7`
# (rounded, mirrored where the face is symmetric), the brows split inner/outer where brow_raise moves
# the brow most (x = 25-35 and 50 mm) and the puffers at the bulge of cheek_puff away from the corners.
PADS = [
    PadDesign(
        "mouth_corner_left",
        (23.1, -32.6, 104.6),
        drives=(Drive("mouth_corner_left_pull", 0, (1.0, 0.0, 0.0)), Drive("mouth_corner_left_raise", 1, UP)),
    ),
    PadDesign(
        "mouth_corner_right",
        (-23.1, -32.6, 104.6),
        drives=(
            Drive("mouth_corner_right_pull", 0, (-1.0, 0.0, 0.0)),
            Drive("mouth_corner_right_raise", 1, UP),
        ),
    ),
    PadDesign(
        "upper_lip",
        (0.0, -24.5, 117.3),
        drives=(Drive("upper_lip_raise", 1, UP), Drive("upper_lip_sideways", 0, (1.0, 0.0, 0.0))),
    ),
    PadDesign("lower_lip", (0.0, -42.0, 108.0), on_jaw=True, drives=(Drive("lower_lip_lower", 0, DOWN),)),
    PadDesign("jaw", (0.0, -62.0, 109.0), on_jaw=True),
    PadDesign("brow_inner_left", (30.0, 60.0, 102.0), drives=(Drive("brow_inner_left_raise", 0, UP),)),
    PadDesign("brow_inner_right", (-30.0, 60.0, 102.0), drives=(Drive("brow_inner_right_raise", 0, UP),)),
    PadDesign("brow_outer_left", (52.0, 60.0, 85.0), drives=(Drive("brow_outer_left_raise", 0, UP),)),
    PadDesign("brow_outer_right", (-52.0, 60.0, 85.0), drives=(Drive("brow_outer_right_raise", 0, UP),)),
    PadDesign("cheek_left", (30.0, -1.0, 100.0), drives=(Drive("cheek_left_raise", 0, UP),)),
    PadDesign("cheek_right", (-30.0, -1.0, 100.0), drives=(Drive("cheek_right_raise", 0, UP),)),
    PadDesign(
        "eyelid_left", (39.3, 40.8, 94.2), drives=(Drive("eyelid_left_close", 0, DOWN, ("eye_blink",)),)
    ),
    PadDesign(
        "eyelid_right", (-39.3, 40.8, 94.2), drives=(Drive("eyelid_right_close", 0, DOWN, ("eye_blink",)),)
    ),
    PadDesign(
        "cheek_puff_left", (42.0, -31.0, 92.0), drives=(Drive("cheek_left_puff", 0, OUT, ("cheek_puff",)),)
    ),
    PadDesign(
        "cheek_puff_right", (-42.0, -31.0, 92.0), drives=(Drive("cheek_right_puff", 0, OUT, ("cheek_puff",)),)
    ),
    # Followers: pads a linkage moves with actuators above (one motor driving several pads, as
    # `head propose` couples them): the cheek a smile lifts, the lower cheek and the jaw's sides and
    # underside, which the open jaw stretches rather than carries rigidly. (Forehead followers of the
    # brows were tried: brow_raise unchanged, 6 other expressions 0.05-0.14 mm worse on the test mesh.)
    PadDesign(
        "cheek_smile_left",
        (53.0, -15.0, 82.0),
        follows=("mouth_corner_left_pull", "mouth_corner_left_raise", "cheek_left_raise"),
    ),
    PadDesign(
        "cheek_smile_right",
        (-53.0, -15.0, 82.0),
        follows=("mouth_corner_right_pull", "mouth_corner_right_raise", "cheek_right_raise"),
    ),
    PadDesign(
        "cheek_lower_left",
        (46.0, -48.0, 80.0),
        follows=("mouth_corner_left_pull", "mouth_corner_left_raise", "jaw_open"),
    ),
    PadDesign(
        "cheek_lower_right",
        (-46.0, -48.0, 80.0),
        follows=("mouth_corner_right_pull", "mouth_corner_right_raise", "jaw_open"),
    ),
    PadDesign("jaw_side_left", (34.0, -64.0, 85.5), follows=("jaw_open", "mouth_corner_left_pull")),
    PadDesign("jaw_side_right", (-34.0, -64.0, 85.5), follows=("jaw_open", "mouth_corner_right_pull")),
    PadDesign("jaw_under", (0.0, -83.0, 80.7), follows=("jaw_open",)),
]
# Static pads: glued to the skull (the rim is glued along its still band, build.still_rim). The nose's
# back moves at most 3.2 mm in any expression; free, the open jaw drags it down by 4+ mm.
STATIC_PADS = [PadDesign("nose", (0.0, 20.0, 120.0))]
# The jaw's angle and slide are fitted to jaw_open on the pads it carries (the chin and the lower lip:
# a rigid jaw fitted also to the skin under the chin misses the chin by 6 mm; ICT's skin there stretches).
JAW_REFERENCE_PADS = ("jaw", "lower_lip")
JAW_EXPRESSION = "jaw_open"
# The condyle's path: forward and down the articular eminence, 30 degrees below the horizontal.
JAW_SLIDE_DIRECTION = (0.0, -0.5, 0.87)


def _compose(outer_matrix: np.ndarray, pose: np.ndarray, origin_mm: np.ndarray) -> np.ndarray:
    """Pose (6,) about origin_mm of `pose` followed by the rigid transform outer_matrix (4x4)."""
    rotation = Rotation.from_rotvec(pose[3:]).as_matrix()
    r = outer_matrix[:3, :3]
    translation = r @ (origin_mm + pose[:3]) + outer_matrix[:3, 3] - origin_mm
    return np.concatenate([translation, Rotation.from_matrix(r @ rotation).as_rotvec()])


class DemoHead:
    """The demo head fitted to a face's motion: pads (name -> scan vertices), origins (their centroids),
    per pad the twist (6,) per unit of each actuator that drives it, and the jaw (hinge, slide per
    degree)."""

    def __init__(self, motion: FaceMotion, pad_vertices: dict[str, np.ndarray]):
        self.motion = motion
        self.area = motion.vertex_area_mm2
        self.pads = dict(pad_vertices)
        self.origins: dict[str, np.ndarray] = {}
        self._pad_twists: dict[str, np.ndarray] = {}  # the face's (K, 6) per pad, about its origin
        expressions = motion.neutral_mm[None] + motion.displacements_mm
        self._fit_jaw()
        for name, vertices in self.pads.items():
            origin, twists, _ = weighted_kabsch(
                motion.neutral_mm[vertices], expressions[:, vertices], self.area[vertices]
            )
            self.origins[name], self._pad_twists[name] = origin, twists
        self.twists: dict[str, dict[str, np.ndarray]] = {}
        for design in PADS:
            self.twists[design.name] = {
                drive.actuator: self._direction(design, drive) for drive in design.drives
            }
        values = self.expression_actuation()
        for design in PADS:
            if design.follows:
                self.twists[design.name] = self._follower(design, values)

    # -- the jaw -------------------------------------------------------------------------------------
    def _jaw_residual(self, angle_deg: float, expression: int, slide_per_deg_mm: np.ndarray) -> np.ndarray:
        """Weighted misfit (3p,) mm of the jaw's reference pads at angle_deg against an expression."""
        matrix = self._jaw_matrix(angle_deg, slide_per_deg_mm)
        moved = self._jaw_points @ matrix[:3, :3].T + matrix[:3, 3]
        target = self._jaw_points + self.motion.displacements_mm[expression, self._jaw_vertices]
        return (self._jaw_weights[:, None] * (moved - target)).ravel()

    def _fit_jaw(self) -> None:
        """The jaw's slide per degree and its angle per expression (K,) deg, fitted by least squares on
        the reference pads: first angle and slide length along JAW_SLIDE_DIRECTION to jaw_open, then
        the angle alone (within the actuator's range) to every expression."""
        self._jaw_vertices = np.concatenate([self.pads[name] for name in JAW_REFERENCE_PADS])
        self._jaw_points = self.motion.neutral_mm[self._jaw_vertices]
        # Each reference pad counts by its own area share, so the large lower lip does not outweigh the chin.
        self._jaw_weights = np.sqrt(
            np.concatenate(
                [self.area[self.pads[n]] / self.area[self.pads[n]].sum() for n in JAW_REFERENCE_PADS]
            )
        )
        k = self.motion.names.index(JAW_EXPRESSION)
        direction = np.asarray(JAW_SLIDE_DIRECTION) / np.linalg.norm(JAW_SLIDE_DIRECTION)
        fit = least_squares(lambda x: self._jaw_residual(x[0], k, direction * x[1] / x[0]), [10.0, 1.0])
        self.jaw_slide_per_deg_mm = direction * fit.x[1] / fit.x[0]
        jaw = ACTUATORS[INDEX[JAW_ACTUATOR]]
        self.jaw_angle_deg = np.array(
            [
                least_squares(
                    lambda x, e=e: self._jaw_residual(x[0], e, self.jaw_slide_per_deg_mm),
                    [fit.x[0] if e == k else 1.0],
                    bounds=([jaw.min], [jaw.max]),
                ).x[0]
                for e in range(len(self.motion.names))
            ]
        )

    def _jaw_matrix(self, angle_deg: float, slide_per_deg_mm: np.ndarray) -> np.ndarray:
        matrix = np.eye(4)
        rotation = Rotation.from_rotvec([np.radians(angle_deg), 0.0, 0.0]).as_matrix()
        matrix[:3, :3] = rotation
        matrix[:3, 3] = JAW_HINGE_MM - rotation @ JAW_HINGE_MM + angle_deg * slide_per_deg_mm
        return matrix

    def jaw_matrix(self, angle_deg: float) -> np.ndarray:
        """4x4 transform of the jaw at angle_deg: turned about the hinge axis, the hinge slid."""
        return self._jaw_matrix(angle_deg, self.jaw_slide_per_deg_mm)

    # -- the pads' drives ----------------------------------------------------------------------------
    def _own_twists(self, name: str) -> np.ndarray:
        """(K, 6) the face's motion of pad `name` about its origin, less the jaw's for a pad on the jaw."""
        twists = self._pad_twists[name]
        if name not in self.jaw_links:
            return twists
        origin = self.origins[name]
        own = []
        for twist, angle in zip(twists, self.jaw_angle_deg, strict=True):
            face = twist_to_pose(twist)[0]
            inverse = np.linalg.inv(self.jaw_matrix(angle))
            own.append(pose_to_twist(_compose(inverse, face, origin))[0])
        return np.array(own)

    def _metric(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        vertices = self.pads[name]
        return twist_jacobian(self.motion.neutral_mm[vertices], self.origins[name]), self.area[vertices]

    def _direction(self, design: PadDesign, drive: Drive) -> np.ndarray:
        twists = self._own_twists(design.name)
        if drive.expressions is not None:
            twists = twists[[self.motion.names.index(n) for n in drive.expressions]]
        jacobian, weights = self._metric(design.name)
        directions, _ = principal_directions(twists, jacobian, weights, min(drive.direction + 1, len(twists)))
        twist = directions[min(drive.direction, len(directions) - 1)]
        return twist if float(twist[:3] @ np.asarray(drive.sign_mm)) >= 0.0 else -twist

    def _follower(self, design: PadDesign, values: np.ndarray) -> dict[str, np.ndarray]:
        """Twists per unit of the actuators a follower follows: the least-squares linear map from those
        actuators' values in the expressions (K, f) to the pad's motion (K, 6) (a linkage's ratio)."""
        columns = [INDEX[name] for name in design.follows]
        ratio, *_ = np.linalg.lstsq(values[:, columns], self._own_twists(design.name), rcond=None)
        return dict(zip(design.follows, ratio, strict=True))

    def expression_actuation(self) -> np.ndarray:
        """(K, 18) actuator values that best make each expression's pad motions (least squares per pad in
        the metric of the pad's displacement; the jaw's angle from its fit), clipped to the ranges."""
        values = np.zeros((len(self.motion.names), len(ACTUATORS)))
        values[:, INDEX[JAW_ACTUATOR]] = self.jaw_angle_deg
        for design in PADS:
            if not design.drives:
                continue  # the jaw and the followers: their actuators are set by other pads
            jacobian, weights = self._metric(design.name)
            metric = np.einsum("p,pia,pib->ab", weights, jacobian, jacobian) / weights.sum()
            basis = np.array([self.twists[design.name][d.actuator] for d in design.drives])  # (d, 6)
            gram = basis @ metric @ basis.T
            solved = np.linalg.solve(gram, basis @ metric @ self._own_twists(design.name).T).T  # (K, d)
            for column, drive in enumerate(design.drives):
                values[:, INDEX[drive.actuator]] = solved[:, column]
        low = np.array([a.min for a in ACTUATORS])
        high = np.array([a.max for a in ACTUATORS])
        return np.clip(values, low, high)

    # -- the mechanism -------------------------------------------------------------------------------
    def link_pose(self, name: str, actuation: np.ndarray) -> np.ndarray:
        """Exact pose (6,) of moving link `name` (translation mm of its origin, rotation vector rad) at
        actuation (18,)."""
        u = np.asarray(actuation, dtype=np.float64)
        origin = self.origins[name]
        twist = np.zeros(6)
        for actuator, per_unit in self.twists.get(name, {}).items():
            twist = twist + u[INDEX[actuator]] * per_unit
        pose = twist_to_pose(twist)[0]
        if name in self.jaw_links:
            pose = _compose(self.jaw_matrix(u[INDEX[JAW_ACTUATOR]]), pose, origin)
        return pose

    @property
    def jaw_links(self) -> list[str]:
        return [d.name for d in PADS if d.on_jaw]

    def calibration_samples(
        self, links: list[str], count: int, seed: int = 0
    ) -> tuple[np.ndarray, np.ndarray]:
        """`count` tracked samples: actuations (N, 18) — the rest pose, each actuator alone at its limits,
        then uniform random combinations — and noisy poses (N, L, 6) of `links`."""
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
        poses = np.array([[self.link_pose(name, row) for name in links] for row in actuations])
        poses[:, :, :3] += rng.normal(0.0, TRACKING_NOISE_MM, poses[:, :, :3].shape)
        poses[:, :, 3:] += rng.normal(0.0, TRACKING_NOISE_RAD, poses[:, :, 3:].shape)
        return actuations, poses
