"""What an engine command writes names no path on this machine: the JSON under its output folder and
the summary it returns name outputs relative to that folder and inputs by their names, so results mean
the same once the folder is moved or downloaded (the service stores them far from its scratch folder).

Each command runs on inputs in one folder and writes into another; neither folder's absolute path may
appear in any JSON it wrote nor in its summary."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.service import small_bundle
from worker.engine.bundle import mesh_bundle
from worker.engine.design import optimize_design
from worker.engine.design.spread import LocalSpread
from worker.engine.evaluate import error_map_files
from worker.engine.fabrication import make_mold
from worker.engine.materials import fit_material_files
from worker.engine.paths import recorded_path
from worker.engine.preview import build_preview


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small bundle, a zip of it, a material curve and an optimize-like result folder."""
    folder = tmp_path_factory.mktemp("inputs")
    bundle = small_bundle.build_small_bundle(folder / "bundle")
    shutil.make_archive(str(folder / "bundle"), "zip", bundle)
    strain = np.linspace(0.02, 0.3, 8)  # a bar's tension curve, roughly linear at E = 90 kPa
    force_n = 90e3 * 10e-6 * strain
    rows = "\n".join(f"{55 * s:.6g},{f:.6g}" for s, f in zip(strain, force_n, strict=True))
    (folder / "tension.csv").write_text("displacement_mm,force_n\n" + rows + "\n")
    (folder / "optimized").mkdir()
    shutil.copyfile(bundle / "skin.vtu", folder / "optimized" / "optimized_skin.vtu")
    return folder


COMMANDS: dict[str, Callable[[Path, Path], dict[str, Any]]] = {
    "mesh": lambda inputs, out: mesh_bundle(inputs / "bundle", out),
    "mold from a zip": lambda inputs, out: make_mold(inputs / "bundle.zip", out, parts=6),
    "errors": lambda inputs, out: error_map_files(
        inputs / "bundle" / "outer.obj", inputs / "bundle" / "targets" / f"{small_bundle.TARGET}.ply", out
    ),
    "fit-material": lambda inputs, out: fit_material_files(
        [inputs / "tension.csv"], out, poisson_ratio=0.45, mesh_scale=4.0
    ),
    "preview of an optimized skin": lambda inputs, out: build_preview(
        inputs / "bundle", out, samples=4, held_out=1, source_dir=inputs / "optimized"
    ),
}


# What each command calls its inputs: by name (a mold's mesh was extracted from the zip to scratch).
EXPECTED: dict[str, dict[str, Any]] = {
    "mesh": {"bundle": "bundle"},
    "mold from a zip": {"source": "skin.vtu"},
    "errors": {"surface_a": "outer.obj", "surface_b": f"{small_bundle.TARGET}.ply"},
    "fit-material": {"inputs": ["tension.csv"]},
    "preview of an optimized skin": {"source": "optimized"},
}


def machine_paths(text: str, *folders: Path) -> list[str]:
    """The folders (as given and resolved) whose absolute path the JSON `text` holds, and any string
    in it that is an absolute path (a scratch folder the command made, say)."""
    candidates = {str(f) for f in folders} | {str(f.resolve()) for f in folders}
    return sorted({c for c in candidates if c in text} | set(_absolute_strings(json.loads(text))))


def _absolute_strings(value: Any) -> list[str]:
    if isinstance(value, str):
        return [value] if value.startswith("/") else []
    items = value.values() if isinstance(value, dict) else value if isinstance(value, list) else []
    return [found for item in items for found in _absolute_strings(item)]


@pytest.mark.parametrize("command", list(COMMANDS))
def test_no_machine_path_in_what_a_command_writes(inputs: Path, tmp_path: Path, command: str) -> None:
    out = tmp_path / "out"
    summary = COMMANDS[command](inputs, out)
    written = sorted(out.rglob("*.json"))
    assert written, f"{command} wrote no JSON"
    for path in written:
        found = machine_paths(path.read_text(), inputs, out)
        assert not found, f"{command}: {path.relative_to(out)} names {found}"
    assert not machine_paths(json.dumps(summary, default=str), inputs, out), f"{command}: summary"
    assert {key: summary[key] for key in EXPECTED[command]} == EXPECTED[command]


def test_recorded_path() -> None:
    out = Path("/data/job/out")
    assert recorded_path(out / "poses" / "a.ply", out) == "poses/a.ply"
    assert recorded_path("/data/job/inputs/a.ply", out) == "a.ply"
    assert recorded_path("/data/job/inputs/bundle/", None) == "bundle"


class CountingSpread(LocalSpread):
    """A local spread that keeps count as the service's does (everything runs here)."""

    def __init__(self) -> None:
        super().__init__(workers=1)
        self.here = 0

    def map(self, function, shared, items):
        self.here += len(items)
        return super().map(function, shared, items)

    def counts(self) -> dict[str, float]:
        return {"here": self.here, "elsewhere": 0, "waited_s": 0.0}


def test_result_json_records_how_the_poses_were_shared(inputs: Path, tmp_path: Path) -> None:
    """The spread's counts land in result.json and the summary alike; without a counting spread, in
    neither (the CLI's result.json is unchanged)."""
    bundle = tmp_path / "bundle"
    shutil.copytree(inputs / "bundle", bundle)
    project = json.loads((bundle / "project.json").read_text())
    [target] = project["targets"]
    project["targets"] = [target, {**target, "name": "lift_twin", "actuation": [2.0]}]
    (bundle / "project.json").write_text(json.dumps(project))
    spread = CountingSpread()
    shared = optimize_design(bundle, tmp_path / "shared", what="actuation", max_iterations=1, spread=spread)
    result = json.loads((tmp_path / "shared" / "result.json").read_text())
    assert shared["pose_evaluations"] == result["pose_evaluations"] == spread.counts()
    assert spread.here > 0
    alone = optimize_design(bundle, tmp_path / "alone", what="actuation", max_iterations=1)
    assert "pose_evaluations" not in alone
    assert "pose_evaluations" not in json.loads((tmp_path / "alone" / "result.json").read_text())
