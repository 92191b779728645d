"""An engine refusal names the file that is wrong, never where it lies: the service shows the message
as a job's error, and the folder it would name is the worker's scratch folder, which tells the job's
user nothing (tests/engine/test_recorded_paths.py holds what the engine writes to the same rule).

Each entry point meets a bad input kept in a deep temporary folder; its InputError must name the
file (or the folder the caller gave, by its name) and hold no part of that folder's path."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from tests.service import small_bundle
from worker.engine.bundle import load_bundle
from worker.engine.bundle.format import open_bundle
from worker.engine.design.refine import refine_region
from worker.engine.design.results import read_result_actuation
from worker.engine.errors import InputError
from worker.engine.fabrication import make_mold
from worker.engine.geometry import read_skin_vtu
from worker.engine.materials import fit_material_files
from worker.engine.paths import error_reason
from worker.engine.preview import build_preview
from worker.engine.preview.model import load_preview

FOREHEAD = {"scan_vertices": [0, 1, 2]}


@pytest.fixture(scope="module")
def deep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder as deep as a worker's scratch: job, step, attempt, inputs."""
    folder = tmp_path_factory.mktemp("scratch") / "17" / "main" / "attempt-1" / "inputs"
    folder.mkdir(parents=True)
    return folder


@pytest.fixture(scope="module")
def bundle(deep: Path) -> Path:
    return small_bundle.build_small_bundle(deep / "bundle")


def _bundle_without_calibration(deep: Path, bundle: Path) -> None:
    broken = deep / "broken-bundle"
    shutil.copytree(bundle, broken)
    calibration = json.loads((broken / "project.json").read_text())["head"]["calibration"]
    (broken / calibration).unlink()
    load_bundle(broken)


def _refine_from(deep: Path, bundle: Path, result: dict | None) -> None:
    """refine from an optimize result folder holding `result` as its result.json (none when None)."""
    coarse = deep / ("optimized" if result is None else "optimized-elsewhere")
    coarse.mkdir(exist_ok=True)
    shutil.copyfile(bundle / "skin.vtu", coarse / "optimized_skin.vtu")
    if result is not None:
        (coarse / "result.json").write_text(json.dumps(result))
    refine_region(bundle, coarse, deep / "refined", FOREHEAD, 3.0)


def _mold_without_tets(deep: Path, bundle: Path) -> None:
    source = deep / "surfaces-only"
    source.mkdir(exist_ok=True)
    shutil.copyfile(bundle / "outer.obj", source / "outer.obj")
    make_mold(source, deep / "mold")


def _material_with_a_bad_row(deep: Path, bundle: Path) -> None:
    (deep / "tension.csv").write_text("displacement_mm,force_n\n0.5,0.01\n1.0,x\n")
    fit_material_files([deep / "tension.csv"], deep / "fit", poisson_ratio=0.45)


def _unreadable_mesh(deep: Path, bundle: Path) -> None:
    (deep / "skin.xyz").write_text("not a mesh\n")
    read_skin_vtu(deep / "skin.xyz")  # meshio's own message quotes the path it was given


def _result_that_is_a_folder(deep: Path, bundle: Path) -> None:
    (deep / "result.json").mkdir(exist_ok=True)
    read_result_actuation(str(deep / "result.json"))  # an OSError's text quotes the path


def _preview_without_its_skin(deep: Path, bundle: Path) -> None:
    (deep / "not-optimized").mkdir(exist_ok=True)
    build_preview(bundle, deep / "preview", samples=4, held_out=1, source_dir=deep / "not-optimized")


# entry point on a bad input -> what its message must still say
CASES: dict[str, tuple[Callable[[Path, Path], object], str]] = {
    "missing bundle": (lambda deep, _: open_bundle(deep / "no-such-bundle").__enter__(), "no-such-bundle"),
    "bundle missing a file": (_bundle_without_calibration, "calibration.csv"),
    "refine from a folder without result.json": (lambda d, b: _refine_from(d, b, None), "result.json"),
    "refine from a result without the pose": (
        lambda d, b: _refine_from(d, b, {"poses": []}),
        f"result.json in the optimize result has no actuation for {small_bundle.TARGET}",
    ),
    "mold source without tets": (_mold_without_tets, "mold source surfaces-only: no tetrahedral skin mesh"),
    "materials CSV with a bad row": (_material_with_a_bad_row, "tension.csv: line 3, column 'force_n'"),
    "unreadable tet mesh": (_unreadable_mesh, "skin.xyz"),
    "result.json that is a folder": (_result_that_is_a_folder, "result.json"),
    "missing preview model": (
        lambda deep, _: load_preview(deep / "no-preview"),
        "no-preview: no preview.npz",
    ),
    "preview of a folder without its skin": (_preview_without_its_skin, "optimized_skin.vtu"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_an_input_error_names_the_file_not_its_folder(deep: Path, bundle: Path, case: str) -> None:
    call, named = CASES[case]
    with pytest.raises(InputError) as caught:
        call(deep, bundle)
    message = str(caught.value)
    assert named in message, message
    for folder in {deep, deep.resolve()}:
        assert str(folder.parent) not in message, message
    assert "attempt-1" not in message, message


def test_error_reason_cuts_a_quoted_path_to_its_name(tmp_path: Path) -> None:
    relative = Path("inputs") / "skin.vtu"
    absolute = Path.cwd() / relative
    assert error_reason(ValueError(f"bad '{absolute}'"), relative) == "bad 'skin.vtu'"
    assert error_reason(ValueError(f"bad '{relative}'"), relative) == "bad 'skin.vtu'"
    missing = tmp_path / "none.json"
    with pytest.raises(OSError) as caught:
        missing.read_text()
    assert error_reason(caught.value, missing) == "No such file or directory"
