"""Where the ICT-FaceKit face data lives: the shared-data setting, and a downloader for users without it.

The face data is never copied into the repository. `ict_face_dir()` resolves `<repo>/../shared/data/
ict-face`, or `$FACECLONING_SHARED_DATA/ict-face`. `download_ict_face(out_dir)` fetches ICT-FaceKit at the
pinned commit and rebuilds the same files as that folder's README describes (vertices 0–6705 and polygons
0–6559 of the generic neutral mesh, quads split along the shorter diagonal in the neutral, x10 to mm,
0.03·jawOpen added to every shape, the 15 expression recipes summed).
"""

from __future__ import annotations

import io
import json
import os
import urllib.request
import zipfile
from pathlib import Path

import numpy as np

from worker.engine.errors import InputError

ICT_COMMIT = "da5f95a607f5e6b37755b38d3385d7f2853732e5"
ICT_ARCHIVE_URL = f"https://github.com/ICT-VGL/ICT-FaceKit/archive/{ICT_COMMIT}.zip"
N_VERTICES, N_POLYGONS = 6706, 6560
SCALE_CM_TO_MM = 10.0
LIP_PART_JAW_OPEN = 0.03
RECIPES: dict[str, dict[str, float]] = {
    "expr_01_smile": {"mouthSmile_L": 1, "mouthSmile_R": 1},
    "expr_02_jaw_open": {"jawOpen": 1},
    "expr_03_mouth_open_half": {"jawOpen": 0.5},
    "expr_04_brow_raise": {"browInnerUp_L": 1, "browInnerUp_R": 1, "browOuterUp_L": 1, "browOuterUp_R": 1},
    "expr_05_brow_lower": {"browDown_L": 1, "browDown_R": 1},
    "expr_06_pucker": {"mouthPucker": 1},
    "expr_07_lip_funnel": {"mouthFunnel": 1},
    "expr_08_frown": {"mouthFrown_L": 1, "mouthFrown_R": 1},
    "expr_09_nose_sneer": {"noseSneer_L": 1, "noseSneer_R": 1},
    "expr_10_cheek_puff": {"cheekPuff_L": 1, "cheekPuff_R": 1},
    "expr_11_eye_blink": {"eyeBlink_L": 1, "eyeBlink_R": 1},
    "expr_12_smile_left": {"mouthSmile_L": 1},
    "expr_13_lip_stretch": {"mouthStretch_L": 1, "mouthStretch_R": 1},
    "expr_14_mouth_left": {"mouthLeft": 1},
    "expr_15_surprise": {
        "jawOpen": 0.35,
        "browInnerUp_L": 1,
        "browInnerUp_R": 1,
        "browOuterUp_L": 1,
        "browOuterUp_R": 1,
        "eyeWide_L": 1,
        "eyeWide_R": 1,
    },
}


def shared_data_dir() -> Path:
    """The shared data folder: $FACECLONING_SHARED_DATA, else <repo>/../shared/data."""
    configured = os.environ.get("FACECLONING_SHARED_DATA")
    if configured:
        return Path(configured)
    return Path(__file__).resolve().parents[3].parent / "shared" / "data"


def ict_face_dir(data_dir: str | Path | None = None) -> Path:
    """Folder holding neutral.obj and the expressions; raises InputError with the way out if absent."""
    folder = Path(data_dir) if data_dir is not None else shared_data_dir() / "ict-face"
    if not (folder / "neutral.obj").is_file():
        raise InputError(
            f"face data not found in {folder} (set FACECLONING_SHARED_DATA, or run "
            "`facecloning demo download --out DIR` and pass --data DIR)"
        )
    return folder


def _read_obj(text: str) -> tuple[np.ndarray, list[list[int]]]:
    vertices, polygons = [], []
    for line in text.splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            vertices.append([float(p) for p in parts[1:4]])
        elif parts[0] == "f":
            polygons.append([int(p.split("/")[0]) - 1 for p in parts[1:]])
    return np.array(vertices), polygons


def split_quads(polygons: list[list[int]], vertices: np.ndarray) -> np.ndarray:
    """Triangles from triangles and quads; a quad is split along its shorter diagonal."""
    triangles = []
    for polygon in polygons:
        if len(polygon) == 3:
            triangles.append(polygon)
        elif len(polygon) == 4:
            a, b, c, d = polygon
            if np.linalg.norm(vertices[a] - vertices[c]) <= np.linalg.norm(vertices[b] - vertices[d]):
                triangles += [[a, b, c], [a, c, d]]
            else:
                triangles += [[a, b, d], [b, c, d]]
        else:
            raise ValueError(f"polygon with {len(polygon)} vertices")
    return np.array(triangles, dtype=np.int64)


def _write_obj(path: Path, vertices: np.ndarray, triangles: np.ndarray, header: str) -> None:
    lines = [f"# {header}"] + [f"v {x:.4f} {y:.4f} {z:.4f}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in triangles]
    path.write_text("\n".join(lines) + "\n")


def rebuild_from_facekit(
    source: dict[str, str],
    out_dir: Path,
    license_text: str,
    n_polygons: int = N_POLYGONS,
    recipes: dict[str, dict[str, float]] | None = None,
) -> list[str]:
    """Write neutral.obj, the 15 expressions and LICENSE.txt from ICT-FaceKit FaceXModel OBJ texts
    (`source`: file name -> text, holding generic_neutral_mesh.obj and the morph targets). The face is
    the first N_VERTICES vertices and the first n_polygons polygons."""
    out_dir.mkdir(parents=True, exist_ok=True)
    neutral, polygons = _read_obj(source["generic_neutral_mesh.obj"])
    polygons = polygons[:n_polygons]
    if max(max(p) for p in polygons) >= N_VERTICES:
        raise InputError("ICT-FaceKit: the face polygons use vertices beyond the narrow face area")
    neutral = neutral[:N_VERTICES]
    triangles = split_quads(polygons, neutral)

    def delta(name: str) -> np.ndarray:
        shape, _ = _read_obj(source[f"{name}.obj"])
        return (shape[:N_VERTICES] - neutral) * SCALE_CM_TO_MM

    base = neutral * SCALE_CM_TO_MM + LIP_PART_JAW_OPEN * delta("jawOpen")
    written = ["neutral.obj"]
    _write_obj(out_dir / "neutral.obj", base, triangles, f"ICT-FaceKit {ICT_COMMIT} neutral (mm)")
    for stem, recipe in (RECIPES if recipes is None else recipes).items():
        shape = base + sum(weight * delta(name) for name, weight in recipe.items())
        _write_obj(
            out_dir / f"{stem}.obj", shape, triangles, f"ICT-FaceKit {ICT_COMMIT} {json.dumps(recipe)}"
        )
        written.append(f"{stem}.obj")
    (out_dir / "LICENSE.txt").write_text(license_text)
    written.append("LICENSE.txt")
    return written


def download_ict_face(out_dir: str | Path, url: str = ICT_ARCHIVE_URL) -> list[str]:
    """Download ICT-FaceKit at the pinned commit and rebuild the face files into out_dir."""
    try:
        with urllib.request.urlopen(url, timeout=120) as response:
            archive = zipfile.ZipFile(io.BytesIO(response.read()))
    except OSError as error:
        raise InputError(f"cannot download {url} ({error})") from error
    source, license_text = {}, ""
    for member in archive.namelist():
        parts = Path(member).parts
        if len(parts) >= 3 and parts[1] == "FaceXModel" and member.endswith(".obj"):
            source[Path(member).name] = archive.read(member).decode()
        if len(parts) == 2 and parts[1].upper().startswith("LICENSE"):
            license_text = archive.read(member).decode()
    header = (
        f"Derived from ICT-FaceKit (github.com/ICT-VGL/ICT-FaceKit), commit {ICT_COMMIT}, folder "
        "FaceXModel/. Copyright (c) 2020 USC Institute for Creative Technologies.\n\n"
    )
    return rebuild_from_facekit(source, Path(out_dir), header + license_text)
