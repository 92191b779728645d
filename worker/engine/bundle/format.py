"""The project bundle, format 1: one portable folder (or .zip) describing a face-cloning project.

`project.json` names every file relative to the bundle root: the neutral face (`skin.outer`), the head
(`skin.inner` surface, or `skin.thickness_mm`, or a ready tet mesh `skin.mesh`), the material, the head's
actuators, links and calibration samples, the target expressions and the design settings. See
docs/bundle-format.md. `load_bundle` reads and validates it completely, and every problem is an InputError
whose one-line message names the file and the field ("project.json: head.links[2].region: ...").
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import shutil
import tempfile
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from worker.engine.errors import InputError
from worker.engine.fem import NeoHookean
from worker.engine.geometry import Surface, check_manifold, check_no_self_intersections, load_surface
from worker.engine.geometry.surface import smooth_vertex_field
from worker.engine.geometry.tolerances import THICKNESS_SMOOTHING_ITERATIONS
from worker.engine.head.actuators import Actuator, check_actuation
from worker.engine.head.mapping import POSE_COORDS
from worker.engine.paths import recorded_path

FORMAT_VERSION = 1
PROJECT_FILE = "project.json"
REGION_KINDS = ("scan_vertices", "inner_nodes", "surface")
# The finest `skin.link_edge_mm` (and `mesh --link-edge`) taken: finer, the bisection at the links
# would make millions of tets.
MIN_LINK_EDGE_MM = 1.0


@dataclass
class LinkSpec:
    """One attachment link. kind: "moving" | "static"; region: one of
    {"scan_vertices": [...], "include_rim": bool} (inner nodes under those outer-scan vertices),
    {"inner_nodes": [...]} (tet-mesh node ids), {"surface": Path, "distance_mm": d} (inner nodes within d
    of an attachment surface). origin_mm: pose origin of a moving link; actuators: declared drivers."""

    name: str
    kind: str
    region: dict[str, Any]
    origin_mm: np.ndarray | None = None
    actuators: list[str] | None = None


@dataclass
class TargetSpec:
    """A target expression: its surface, whether it corresponds vertex-to-vertex with the outer scan,
    and an optional hand-set actuation."""

    name: str
    path: Path
    surface: Surface
    dense: bool
    actuation: np.ndarray | None = None


@dataclass
class Bundle:
    """A validated bundle. Paths are absolute inside `root` (a temporary folder for a zip)."""

    root: Path
    data: dict[str, Any]
    outer: Surface
    skin_kind: str  # "inner" | "thickness" | "mesh"
    inner_path: Path | None
    thickness_mm: np.ndarray | None
    mesh_path: Path | None
    target_edge_mm: float
    material: NeoHookean  # the skin's silicone, parsed once from `material`
    density_kg_m3: float
    actuators: list[Actuator]
    links: list[LinkSpec]
    calibration_actuations: np.ndarray
    calibration_poses: np.ndarray  # (N, L_moving, 6)
    targets: list[TargetSpec] = field(default_factory=list)
    design: dict[str, Any] = field(default_factory=dict)
    link_edge_mm: float | None = None  # the mesh refined to this edge at the links (None: not refined)

    @property
    def moving_links(self) -> list[LinkSpec]:
        return [link for link in self.links if link.kind == "moving"]

    @property
    def static_links(self) -> list[LinkSpec]:
        return [link for link in self.links if link.kind == "static"]

    def target(self, name: str) -> TargetSpec:
        for target in self.targets:
            if target.name == name:
                return target
        raise InputError(
            f"{PROJECT_FILE}: targets: no target named '{name}' "
            f"(have: {', '.join(t.name for t in self.targets) or 'none'})"
        )


@contextlib.contextmanager
def open_bundle(path: str | Path) -> Iterator[Bundle]:
    """Load and validate a bundle folder or .zip; a zip is extracted to a temporary folder that lives for
    the `with` block."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{recorded_path(path)}: bundle not found")
    if path.is_dir():
        yield load_bundle(path)
        return
    if not zipfile.is_zipfile(path):
        raise InputError(f"{path.name}: neither a bundle folder nor a .zip file")
    work = Path(tempfile.mkdtemp(prefix="facecloning-bundle-"))
    try:
        with zipfile.ZipFile(path) as archive:
            for member in archive.namelist():
                # Refuse absolute paths and '..' so a bundle cannot write outside its folder.
                if member.startswith("/") or ".." in Path(member).parts:
                    raise InputError(f"{path.name}: unsafe path in zip: {member}")
            archive.extractall(work)
        candidates = sorted(work.rglob(PROJECT_FILE), key=lambda p: len(p.parts))
        if not candidates:
            raise InputError(f"{path.name}: no {PROJECT_FILE} in the zip")
        yield load_bundle(candidates[0].parent)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def bundle_digest(path: str | Path) -> str:
    """A bundle's identity by its content: the SHA-256 of a .zip's bytes, or of a folder's files (each
    relative name and its bytes, in name order). For keys that must hold wherever the bundle is kept,
    e.g. a checkpoint's: a service step's every attempt reads its bundle from a folder of its own."""
    path = Path(path)
    digest = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for file in files:
        if file != path:
            digest.update(file.relative_to(path).as_posix().encode() + b"\0")
        with file.open("rb") as stream:
            for block in iter(lambda: stream.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


def _field(data: dict[str, Any], key: str, where: str, kinds: type | tuple[type, ...]) -> Any:
    if key not in data:
        raise InputError(f"{PROJECT_FILE}: {where}{key}: missing")
    value = data[key]
    if isinstance(value, bool) and kinds is not bool or not isinstance(value, kinds):
        raise InputError(f"{PROJECT_FILE}: {where}{key}: expected {_kind_name(kinds)}, got {value!r}")
    return value


def _kind_name(kinds: type | tuple[type, ...]) -> str:
    kinds = kinds if isinstance(kinds, tuple) else (kinds,)
    names = {
        int: "a number",
        float: "a number",
        str: "a string",
        list: "a list",
        dict: "an object",
        bool: "true/false",
    }
    return " or ".join(dict.fromkeys(names.get(k, k.__name__) for k in kinds))


def _number(data: dict[str, Any], key: str, where: str, positive: bool = False) -> float:
    value = float(_field(data, key, where, (int, float)))
    if not np.isfinite(value) or (positive and value <= 0):
        raise InputError(
            f"{PROJECT_FILE}: {where}{key}: must be a {'positive ' if positive else ''}"
            f"finite number, got {value}"
        )
    return value


def _file(root: Path, name: Any, where: str) -> Path:
    if not isinstance(name, str) or not name:
        raise InputError(f"{PROJECT_FILE}: {where}: expected a file name, got {name!r}")
    path = (root / name).resolve()
    if root.resolve() not in path.parents and path != root.resolve():
        raise InputError(f"{PROJECT_FILE}: {where}: '{name}' points outside the bundle")
    if not path.is_file():
        raise InputError(f"{PROJECT_FILE}: {where}: file '{name}' not found in the bundle")
    return path


def _check_design_poses(design: dict[str, Any], target_names: list[str]) -> None:
    """`design.poses`, when present: the design set, a non-empty list of target names."""
    poses = design.get("poses")
    if poses is None:
        return
    if not isinstance(poses, list) or not poses or not all(isinstance(p, str) for p in poses):
        raise InputError(f"{PROJECT_FILE}: design.poses: expected a non-empty list of target names")
    unknown = [p for p in poses if p not in target_names]
    if unknown:
        raise InputError(f"{PROJECT_FILE}: design.poses: no target named {', '.join(map(repr, unknown))}")


def load_bundle(root: str | Path) -> Bundle:
    """Read and validate the bundle in folder `root`. Raises InputError naming file and field."""
    root = Path(root)
    project = root / PROJECT_FILE
    if not project.is_file():
        raise InputError(f"{root.name}: {PROJECT_FILE} not found")
    try:
        data = json.loads(project.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise InputError(f"{PROJECT_FILE}: not valid JSON ({error})") from error
    if not isinstance(data, dict):
        raise InputError(f"{PROJECT_FILE}: top level must be an object")
    if data.get("format") != FORMAT_VERSION:
        raise InputError(f"{PROJECT_FILE}: format: expected {FORMAT_VERSION}, got {data.get('format')!r}")
    if data.get("units") != "mm":
        raise InputError(f'{PROJECT_FILE}: units: expected "mm", got {data.get("units")!r}')

    skin = _field(data, "skin", "", dict)
    outer_path = _file(root, skin.get("outer"), "skin.outer")
    outer = load_surface(outer_path)
    check_manifold(outer, f"{outer_path.name} (skin.outer)")
    check_no_self_intersections(outer, f"{outer_path.name} (skin.outer)")
    inner_path = mesh_path = None
    thickness = None
    # A ready mesh wins; the head surface (inner or thickness) may sit beside it and is then still used
    # to map mesh nodes to the scan vertices they lie under.
    if "inner" in skin:
        skin_kind, inner_path = "inner", _file(root, skin["inner"], "skin.inner")
    elif "thickness_mm" in skin:
        skin_kind, thickness = "thickness", _thickness(root, skin["thickness_mm"], outer)
    elif "mesh" not in skin:
        raise InputError(f"{PROJECT_FILE}: skin: needs one of 'inner', 'thickness_mm' or 'mesh'")
    if "mesh" in skin:
        skin_kind, mesh_path = "mesh", _file(root, skin["mesh"], "skin.mesh")
    target_edge = _number(skin, "target_edge_mm", "skin.", positive=True) if "target_edge_mm" in skin else 4.0
    link_edge = _number(skin, "link_edge_mm", "skin.", positive=True) if "link_edge_mm" in skin else None
    if link_edge is not None and link_edge < MIN_LINK_EDGE_MM:
        raise InputError(
            f"{PROJECT_FILE}: skin.link_edge_mm: {link_edge:g} mm; must be at least {MIN_LINK_EDGE_MM:g} mm "
            "(finer, the refinement at the links would make millions of tets)"
        )

    material, density_kg_m3 = _material(root, data.get("material"))
    head = _field(data, "head", "", dict)
    actuators = _actuators(_field(head, "actuators", "head.", list))
    links = _links(root, _field(head, "links", "head.", list), outer, actuators)
    calibration_path = _file(root, head.get("calibration"), "head.calibration")
    actuations, poses = read_calibration(
        calibration_path, actuators, [lk.name for lk in links if lk.kind == "moving"]
    )
    targets = _targets(root, data.get("targets", []), outer, actuators)
    design = data.get("design", {})
    if not isinstance(design, dict):
        raise InputError(f"{PROJECT_FILE}: design: expected an object")
    _check_design_poses(design, [t.name for t in targets])
    bundle = Bundle(
        root,
        data,
        outer,
        skin_kind,
        inner_path,
        thickness,
        mesh_path,
        target_edge,
        material,
        density_kg_m3,
        actuators,
        links,
        actuations,
        poses,
        targets,
        design,
        link_edge,
    )
    return bundle


def _thickness(root: Path, spec: Any, outer: Surface) -> np.ndarray:
    """thickness_mm: a number; a CSV file with one value per outer vertex; or
    {"default": d, "regions": [{"scan_vertices": [...], "thickness_mm": t}, ...]}."""
    n = outer.n_vertices
    if isinstance(spec, (int, float)) and not isinstance(spec, bool):
        values = np.full(n, float(spec))
    elif isinstance(spec, str):
        path = _file(root, spec, "skin.thickness_mm")
        try:
            values = np.loadtxt(path, delimiter=",", ndmin=1, dtype=np.float64).ravel()
        except ValueError as error:
            raise InputError(f"{path.name} (skin.thickness_mm): not a column of numbers ({error})") from error
        if values.size != n:
            raise InputError(
                f"{path.name} (skin.thickness_mm): {values.size} values, the outer surface has {n} vertices"
            )
    elif isinstance(spec, dict):
        values = np.full(n, _number(spec, "default", "skin.thickness_mm."))
        for index, region in enumerate(spec.get("regions", [])):
            where = f"skin.thickness_mm.regions[{index}]."
            vertices = _indices(_field(region, "scan_vertices", where, list), n, where + "scan_vertices")
            values[vertices] = _number(region, "thickness_mm", where, positive=True)
        values = smooth_vertex_field(values, outer.faces, THICKNESS_SMOOTHING_ITERATIONS)
    else:
        raise InputError(f"{PROJECT_FILE}: skin.thickness_mm: expected a number, a CSV file or an object")
    if not np.all(np.isfinite(values)) or np.any(values <= 0):
        raise InputError(f"{PROJECT_FILE}: skin.thickness_mm: every thickness must be positive")
    return values


def _indices(values: list[Any], limit: int, where: str) -> np.ndarray:
    try:
        array = np.asarray(values, dtype=np.int64)
    except (TypeError, ValueError) as error:
        raise InputError(f"{PROJECT_FILE}: {where}: expected integer indices") from error
    if array.size and (array.min() < 0 or array.max() >= limit):
        raise InputError(f"{PROJECT_FILE}: {where}: index out of range 0..{limit - 1}")
    return array


def _material(root: Path, spec: Any) -> tuple[NeoHookean, float]:
    """material: {youngs_modulus_pa, poisson_ratio, density_kg_m3} or the name of a JSON file with those
    keys (a `facecloning fit-material` result); returns the law and the density in kg/m^3 (1070, a
    platinum silicone's, when not given)."""
    where = "material."
    if isinstance(spec, str):
        path = _file(root, spec, "material")
        try:
            spec = json.loads(path.read_text())
        except json.JSONDecodeError as error:
            raise InputError(f"{path.name} (material): not valid JSON ({error})") from error
        spec = spec.get("material", spec) if isinstance(spec, dict) else spec
        where = f"material ({path.name})."
    if not isinstance(spec, dict):
        raise InputError(f"{PROJECT_FILE}: material: expected an object or a fit file name")
    youngs_modulus_pa = _number(spec, "youngs_modulus_pa", where, positive=True)
    poisson_ratio = _number(spec, "poisson_ratio", where)
    if not 0.0 <= poisson_ratio < 0.5:
        raise InputError(f"{PROJECT_FILE}: {where}poisson_ratio: must be in [0, 0.5), got {poisson_ratio}")
    density_kg_m3 = (
        _number(spec, "density_kg_m3", where, positive=True) if "density_kg_m3" in spec else 1070.0
    )
    return NeoHookean(youngs_modulus_pa, poisson_ratio), density_kg_m3


def _actuators(items: list[Any]) -> list[Actuator]:
    actuators = []
    for index, item in enumerate(items):
        where = f"head.actuators[{index}]."
        if not isinstance(item, dict):
            raise InputError(f"{PROJECT_FILE}: head.actuators[{index}]: expected an object")
        name = _field(item, "name", where, str)
        low, high = _number(item, "min", where), _number(item, "max", where)
        rest = _number(item, "rest", where) if "rest" in item else 0.0
        if not low < high:
            raise InputError(f"{PROJECT_FILE}: {where}min/max: min {low} must be below max {high}")
        if not low <= rest <= high:
            raise InputError(f"{PROJECT_FILE}: {where}rest: {rest} outside [{low}, {high}]")
        actuators.append(Actuator(name, low, high, rest, str(item.get("unit", ""))))
    names = [a.name for a in actuators]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise InputError(f"{PROJECT_FILE}: head.actuators: duplicate names {', '.join(duplicates)}")
    if not actuators:
        raise InputError(f"{PROJECT_FILE}: head.actuators: empty")
    return actuators


def _links(root: Path, items: list[Any], outer: Surface, actuators: list[Actuator]) -> list[LinkSpec]:
    links = []
    for index, item in enumerate(items):
        where = f"head.links[{index}]."
        if not isinstance(item, dict):
            raise InputError(f"{PROJECT_FILE}: head.links[{index}]: expected an object")
        name = _field(item, "name", where, str)
        kind = _field(item, "kind", where, str)
        if kind not in ("moving", "static"):
            raise InputError(f'{PROJECT_FILE}: {where}kind: expected "moving" or "static", got {kind!r}')
        region = _region(root, _field(item, "region", where, dict), outer, where + "region")
        origin = None
        if kind == "moving":
            origin = np.asarray(_field(item, "origin_mm", where, list), dtype=np.float64)
            if origin.shape != (3,) or not np.all(np.isfinite(origin)):
                raise InputError(f"{PROJECT_FILE}: {where}origin_mm: expected three numbers")
        declared = item.get("actuators")
        if declared is not None:
            names = [a.name for a in actuators]
            if not isinstance(declared, list) or any(a not in names for a in declared):
                raise InputError(f"{PROJECT_FILE}: {where}actuators: must list names of head.actuators")
        links.append(LinkSpec(name, kind, region, origin, declared))
    names = [link.name for link in links]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise InputError(f"{PROJECT_FILE}: head.links: duplicate names {', '.join(duplicates)}")
    return links


def _region(root: Path, region: dict[str, Any], outer: Surface, where: str) -> dict[str, Any]:
    kinds = [k for k in REGION_KINDS if k in region]
    if len(kinds) != 1:
        raise InputError(f"{PROJECT_FILE}: {where}: needs exactly one of {', '.join(REGION_KINDS)}")
    kind = kinds[0]
    if kind == "surface":
        path = _file(root, region["surface"], where + ".surface")
        distance = _number(region, "distance_mm", where + ".", positive=True)
        return {"surface": load_surface(path), "surface_path": path, "distance_mm": distance}
    limit = outer.n_vertices if kind == "scan_vertices" else np.iinfo(np.int64).max
    indices = _indices(_field(region, kind, where + ".", list), limit, f"{where}.{kind}")
    if indices.size == 0:
        raise InputError(f"{PROJECT_FILE}: {where}.{kind}: empty list, the link selects no node")
    return {kind: indices, "include_rim": bool(region.get("include_rim", False))}


def calibration_columns(actuators: list[Actuator], moving_links: list[str]) -> list[str]:
    return [a.name for a in actuators] + [f"{link}_{c}" for link in moving_links for c in POSE_COORDS]


def write_calibration(
    path: Path, actuators: list[Actuator], moving_links: list[str], actuations: np.ndarray, poses: np.ndarray
) -> None:
    """Write a calibration CSV that `read_calibration` reads back: actuations (N, a), poses (N, L, 6) in
    moving_links order (translations to 1e-5 mm, rotations to 1e-5 rad)."""
    with Path(path).open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(calibration_columns(actuators, moving_links))
        for row, pose in zip(actuations, poses, strict=True):
            writer.writerow([f"{v:.4f}" for v in row] + [f"{v:.5f}" for v in np.ravel(pose)])


def read_calibration(
    path: Path, actuators: list[Actuator], moving_links: list[str]
) -> tuple[np.ndarray, np.ndarray]:
    """Rows of a calibration CSV → actuations (N, a) and poses (N, L, 6). Every actuator column and each
    moving link's `<link>_tx.._rz` column must be present; values must be numbers within range."""
    with path.open(newline="") as handle:
        reader = csv.reader(handle)
        try:
            header = next(reader)
        except StopIteration:
            raise InputError(f"{path.name} (head.calibration): empty file") from None
        rows = [row for row in reader if row]
    header = [h.strip() for h in header]
    needed = calibration_columns(actuators, moving_links)
    missing = [c for c in needed if c not in header]
    if missing:
        raise InputError(
            f"{path.name} (head.calibration): missing column(s) {', '.join(missing[:6])}"
            f"{' ...' if len(missing) > 6 else ''}"
        )
    columns = [header.index(c) for c in needed]
    values = np.zeros((len(rows), len(needed)))
    for line, row in enumerate(rows, start=2):
        try:
            values[line - 2] = [float(row[c]) for c in columns]
        except (ValueError, IndexError) as error:
            raise InputError(
                f"{path.name} (head.calibration): line {line}: not a full row of numbers"
            ) from error
    if not np.all(np.isfinite(values)):
        raise InputError(f"{path.name} (head.calibration): non-finite values")
    a = len(actuators)
    for line, row in enumerate(values[:, :a], start=2):
        check_actuation(row, actuators, f"{path.name} (head.calibration) line {line}")
    return values[:, :a], values[:, a:].reshape(len(rows), len(moving_links), 6)


def _targets(root: Path, items: Any, outer: Surface, actuators: list[Actuator]) -> list[TargetSpec]:
    if not isinstance(items, list):
        raise InputError(f"{PROJECT_FILE}: targets: expected a list")
    targets = []
    for index, item in enumerate(items):
        where = f"targets[{index}]."
        if not isinstance(item, dict):
            raise InputError(f"{PROJECT_FILE}: targets[{index}]: expected an object")
        name = _field(item, "name", where, str)
        path = _file(root, item.get("mesh"), where + "mesh")
        surface = load_surface(path)
        dense = bool(item.get("dense", True))
        if dense and surface.n_vertices != outer.n_vertices:
            raise InputError(
                f"{path.name} ({where}mesh): {surface.n_vertices} vertices, the outer has "
                f'{outer.n_vertices}; set "dense": false for a free scan matched by closest '
                "point"
            )
        actuation = None
        if item.get("actuation") is not None:
            if not isinstance(item["actuation"], list):
                raise InputError(f"{PROJECT_FILE}: {where}actuation: expected a list of numbers")
            actuation = check_actuation(item["actuation"], actuators, f"{PROJECT_FILE}: {where}actuation")
        targets.append(TargetSpec(name, path, surface, dense, actuation))
    names = [t.name for t in targets]
    if len(set(names)) != len(names):
        raise InputError(f"{PROJECT_FILE}: targets: duplicate names")
    return targets
