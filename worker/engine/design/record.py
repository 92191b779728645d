"""Convergence record and checkpoints shared by both optimizers.

`ConvergenceRecord` keeps one row per iteration (objective, matching error mean/max in mm, residual
force norm in N, step, elapsed seconds, and where the optimizer has them its first-order optimality,
damping and smallest step radius), writes it as JSON and plots it as PNG. `Checkpoint` saves the
optimizer state every iteration into `checkpoint_dir` under a signature of the problem, so a rerun
with the same arguments (a worker restarted after being killed) resumes where the last one stopped.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np


class ConvergenceRecord:
    def __init__(self, rows: list[dict] | None = None):
        self.rows: list[dict] = list(rows or [])
        self._start = time.perf_counter() - (self.rows[-1]["time_s"] if self.rows else 0.0)

    def add(
        self,
        iteration: int,
        objective: float,
        errors_mm: np.ndarray,
        residual_norm_n: float,
        step: float,
        optimality: float | None = None,
        damping: float | None = None,
        radius: float | None = None,
    ) -> dict:
        """One iteration's row; optimality is the optimizer's first-order measure (the projected
        gradient's infinity norm), damping its Levenberg-Marquardt damping and radius its smallest
        step radius (absent while no parameter has one), where it has them."""
        row = {
            "iteration": int(iteration),
            "objective": float(objective),
            "match_error_mean_mm": float(np.mean(errors_mm)) if len(errors_mm) else 0.0,
            "match_error_max_mm": float(np.max(errors_mm)) if len(errors_mm) else 0.0,
            "residual_norm_n": float(residual_norm_n),
            "step": float(step),
            "time_s": time.perf_counter() - self._start,
        }
        if optimality is not None:
            row["optimality"] = float(optimality)
        if damping is not None:
            row["damping"] = float(damping)
        if radius is not None and np.isfinite(radius):
            row["radius"] = float(radius)
        self.rows.append(row)
        return row

    def save(self, out_dir: Path, stem: str = "convergence") -> list[Path]:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        path_json = out_dir / f"{stem}.json"
        path_json.write_text(json.dumps(self.rows, indent=1))
        path_png = out_dir / f"{stem}.png"
        # matplotlib only where a record is drawn (a second's import the optimizers never need), and
        # its file-only backend chosen before pyplot loads (no display on a worker).
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        with_optimality = any("optimality" in r for r in self.rows)
        fig, axes = plt.subplots(1, 4 if with_optimality else 3, figsize=(16 if with_optimality else 12, 3.4))
        it = [r["iteration"] for r in self.rows]
        axes[0].semilogy(it, [max(r["objective"], 1e-30) for r in self.rows], "o-")
        axes[0].set_title("objective")
        axes[1].semilogy(it, [max(r["match_error_max_mm"], 1e-16) for r in self.rows], "o-", label="max")
        axes[1].semilogy(it, [max(r["match_error_mean_mm"], 1e-16) for r in self.rows], "s-", label="mean")
        axes[1].set_title("matching error (mm)")
        axes[1].legend()
        axes[2].semilogy(it, [max(r["residual_norm_n"], 1e-30) for r in self.rows], "o-")
        axes[2].set_title("residual force norm (N)")
        if with_optimality:
            rows = [r for r in self.rows if "optimality" in r]
            axes[3].semilogy(
                [r["iteration"] for r in rows], [max(r["optimality"], 1e-30) for r in rows], "o-"
            )
            axes[3].set_title("optimality (KKT residual)")
        for ax in axes:
            ax.set_xlabel("iteration")
        fig.tight_layout()
        fig.savefig(path_png, dpi=90)
        plt.close(fig)
        return [path_json, path_png]


class Checkpoint:
    """State (arrays + record rows) under `directory`/design_<signature>.npz; no-op without a directory."""

    def __init__(self, directory: str | Path | None, signature: dict):
        self.path = None
        if directory is not None:
            key = hashlib.sha256(json.dumps(signature, sort_keys=True, default=str).encode()).hexdigest()[:16]
            self.path = Path(directory) / f"design_{key}.npz"
            self.path.parent.mkdir(parents=True, exist_ok=True)

    def load(self) -> dict | None:
        if self.path is None or not self.path.exists():
            return None
        with np.load(self.path, allow_pickle=False) as data:
            state = {k: data[k] for k in data.files}
        state["rows"] = json.loads(str(state.pop("rows_json")))
        return state

    def save(self, rows: list[dict], **arrays: np.ndarray) -> None:
        if self.path is None:
            return
        tmp = self.path.with_suffix(".tmp.npz")
        np.savez(tmp, rows_json=np.array(json.dumps(rows)), **arrays)
        tmp.replace(self.path)  # atomic: a kill mid-write leaves the previous checkpoint
