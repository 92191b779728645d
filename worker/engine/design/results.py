"""Reading an earlier `optimize` result back: each target's actuation (result.json → poses[].actuation)
and equilibrium (poses[].state → states/NAME.npy), to start a later run where that one ended."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from worker.engine.errors import InputError
from worker.engine.paths import error_reason, recorded_path


def read_result_actuation(
    path: str, where: str = "--actuation-from", folder: str | Path | None = None
) -> dict:
    """target name -> {actuator: value} from an optimize result.json. Errors say `where` and name the
    file by its path relative to `folder`, or by its name when None (`recorded_path`)."""
    name = recorded_path(path, folder)
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise InputError(f"{where}: {name} does not exist") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InputError(
            f"{where}: {name} is not a readable JSON file ({error_reason(error, path)})"
        ) from None
    poses = data.get("poses") if isinstance(data, dict) else None
    if not isinstance(poses, list) or not all(
        isinstance(p, dict) and isinstance(p.get("name"), str) and isinstance(p.get("actuation"), dict)
        for p in poses
    ):
        raise InputError(f"{where}: {name} is not an optimize result (no poses[] with name and actuation)")
    return {p["name"]: p["actuation"] for p in poses}


def read_result_states(path: str) -> dict:
    """target name -> equilibrium (n, 3) from the states/*.npy an optimize result lists (missing or
    unreadable ones are left out: the run then simulates that target from rest)."""
    root = Path(path).parent
    states = {}
    for pose in json.loads(Path(path).read_text()).get("poses", []):
        state = pose.get("state") if isinstance(pose, dict) else None
        if isinstance(state, str) and (root / state).is_file():
            try:
                states[pose["name"]] = np.load(root / state, allow_pickle=False)
            except (OSError, ValueError):
                continue
    return states
