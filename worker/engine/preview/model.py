"""The reduced model of a designed skin as one file: `preview.npz` (float32 arrays), read back into a
`PreviewModel` that predicts the outer scan surface for any actuation in milliseconds (one k x 3q
product: 74 modes x 20,118 numbers on the demo head).

    outer(a) = rest_outer_mm + reshape(mean_mm + c(u(a)) @ basis, (q, 3)),  u = 2 (a - low) / (high - low) - 1

with c the coefficient map of fit.py. The same arrays, in the same order, are what a browser needs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from worker.engine.errors import InputError
from worker.engine.geometry import save_surface
from worker.engine.head import Actuator, check_actuation
from worker.engine.paths import error_reason, recorded_path

from .fit import CoefficientMap, normalize

FORMAT = 1
FILE_NAME = "preview.npz"


@dataclass
class PreviewModel:
    """names: actuator names; low, high, rest: (n,) actuator ranges and rest values; rest_outer_mm:
    (q, 3) the outer scan at rest; faces: (m, 3) its triangles; mean_mm: (3q,) mean displacement;
    basis: (k, 3q) orthonormal displacement modes; coefficients: the map u -> (k,) mode weights."""

    names: list[str]
    low: np.ndarray
    high: np.ndarray
    rest: np.ndarray
    rest_outer_mm: np.ndarray
    faces: np.ndarray
    mean_mm: np.ndarray
    basis: np.ndarray
    coefficients: CoefficientMap

    def displacements_mm(self, actuations: np.ndarray) -> np.ndarray:
        """(p, q, 3) predicted outer-surface displacements for actuations (p, n)."""
        u = normalize(np.atleast_2d(actuations), self.low, self.high)
        flat = self.mean_mm + self.coefficients(u) @ self.basis
        return flat.reshape(len(u), -1, 3)

    def predict_outer_mm(self, actuation: np.ndarray) -> np.ndarray:
        """(q, 3) predicted outer surface, scan vertex order, for one actuation (n,)."""
        return self.rest_outer_mm + self.displacements_mm(np.asarray(actuation, dtype=np.float64)[None])[0]

    @property
    def actuators(self) -> list[Actuator]:
        return [
            Actuator(name, float(lo), float(hi), float(r))
            for name, lo, hi, r in zip(self.names, self.low, self.high, self.rest, strict=True)
        ]

    def save(self, path: Path) -> int:
        """Write the model as float32 arrays (indices as int32, exponents as uint8); returns the bytes.
        Stored, not deflated: float32 modes deflate by 8 % only (6.4 MB stored, 5.9 MB deflated on
        the demo head), and a browser then reads each array straight from the zip
        (frontend/src/preview.js)."""
        c = self.coefficients
        np.savez(
            path,
            format=np.int32(FORMAT),
            names=np.array(self.names).astype("U64"),
            low=_f32(self.low),
            high=_f32(self.high),
            rest=_f32(self.rest),
            rest_outer_mm=_f32(self.rest_outer_mm),
            faces=np.ascontiguousarray(self.faces, dtype=np.int32),
            mean_mm=_f32(self.mean_mm),
            basis=_f32(self.basis),
            centers=_f32(c.centers),
            rbf_weights=_f32(c.rbf_weights),
            exponents=np.ascontiguousarray(c.exponents, dtype=np.uint8),
            poly_weights=_f32(c.poly_weights),
            map_name=np.array(c.name),
            map_parameter=np.float64(c.parameter),
            map_loo_rms=np.float64(c.loo_rms),
        )
        return Path(path).stat().st_size


def load_preview(path: str | Path) -> PreviewModel:
    """Read a preview.npz (or the folder holding one); InputError when it is missing or not one."""
    given, path = recorded_path(path), Path(path)
    if path.is_dir():
        path = path / FILE_NAME
    if not path.is_file():
        raise InputError(f"{given}: no {FILE_NAME} (not a `preview build` output)")
    try:
        data = np.load(path, allow_pickle=False)
        if int(data["format"]) != FORMAT:
            raise InputError(f"{path.name}: preview format {int(data['format'])}, this engine reads {FORMAT}")
        f64 = {
            key: data[key].astype(np.float64)
            for key in (
                "low",
                "high",
                "rest",
                "rest_outer_mm",
                "mean_mm",
                "basis",
                "centers",
                "rbf_weights",
                "poly_weights",
            )
        }
        coefficients = CoefficientMap(
            str(data["map_name"]),
            f64["centers"],
            f64["rbf_weights"],
            data["exponents"].astype(np.int64),
            f64["poly_weights"],
            float(data["map_loo_rms"]),
            float(data["map_parameter"]),
        )
        return PreviewModel(
            [str(n) for n in data["names"]],
            f64["low"],
            f64["high"],
            f64["rest"],
            f64["rest_outer_mm"],
            data["faces"].astype(np.int64),
            f64["mean_mm"],
            f64["basis"],
            coefficients,
        )
    except (KeyError, ValueError, OSError) as error:
        raise InputError(f"{path.name}: not a readable preview model ({error_reason(error, path)})") from None


def evaluate_preview(
    preview_path: str | Path, actuation: Sequence[float] | np.ndarray, out_path: str | Path
) -> dict[str, Any]:
    """Write the predicted outer surface for `actuation` (one value per actuator, checked against the
    ranges) to out_path (.ply, the scan's vertex order, as simulate-pose's deformed_outer.ply);
    returns {"actuation": {name: value}, "vertices", "displacement_max_mm", "file" (its name)}."""
    model = load_preview(preview_path)
    values = check_actuation(actuation, model.actuators)
    outer = model.predict_outer_mm(values)
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_surface(out, outer, model.faces)
    moved = np.linalg.norm(outer - model.rest_outer_mm, axis=1)
    return {
        "actuation": dict(zip(model.names, map(float, values), strict=True)),
        "vertices": len(outer),
        "displacement_max_mm": float(moved.max()),
        "file": out.name,
    }


def _f32(array: np.ndarray) -> np.ndarray:
    # C order always: a transposed array would be saved Fortran-ordered, which readers must then undo
    return np.ascontiguousarray(array, dtype=np.float32)
