"""`facecloning validate thickness-recovery` end to end (the curved shell, the paper's Sec. 9 check) and
the one-line exit-2 answers to bad input of both design commands."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "worker.cli.main", *args], capture_output=True, text=True, timeout=600
    )


@pytest.mark.slow
def test_shell_thickness_recovery_cli(tmp_path):
    proc = _cli(
        "validate",
        "thickness-recovery",
        "--shape",
        "shell",
        "--seed",
        "5",
        "--method",
        "adjoint",
        "--out",
        str(tmp_path),
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["converged"] is True
    assert result["alpha_error_max_rel"] <= 1e-3
    assert result["match_error_mm_max"] <= 0.01
    assert result["match_error_mm_before"]["max"] > 0.05  # there was something to recover
    assert (tmp_path / "convergence.json").exists() and (tmp_path / "convergence.png").stat().st_size > 0


@pytest.mark.parametrize(
    "args, message",
    [
        (["validate", "thickness-recovery", "--shape", "cube", "--out", "x"], "invalid choice"),
        (["validate", "thickness-recovery", "--workers", "0", "--out", "x"], "--workers"),
        (["optimize", "no/such/bundle", "--out", "x"], "error"),
        (["optimize", "b", "--out", "x", "--poses", ","], "--poses"),
    ],
)
def test_bad_input_is_one_line_exit_2(args, message, tmp_path):
    proc = _cli(*args)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
