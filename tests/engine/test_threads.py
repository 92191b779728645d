"""The engine keeps the numerical libraries' thread pools from spinning against each other
(worker/engine/threads.py): the environment the pools read is set, and OpenBLAS libraries that were
loaded before the engine are limited at run time."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
from threadpoolctl import threadpool_info

import worker.engine  # noqa: F401  (configures the pools on import)
from worker.engine.threads import ENVIRONMENT


def test_environment_defaults_are_set_on_import():
    for name in ENVIRONMENT:
        assert name in os.environ


def test_openblas_loaded_before_the_engine_is_limited():
    np.ones(3) @ np.ones(3)  # numpy's OpenBLAS is loaded (it was imported before the engine)
    openblas = [pool for pool in threadpool_info() if pool["internal_api"] == "openblas"]
    wanted = int(os.environ["OPENBLAS_NUM_THREADS"])
    assert openblas and all(pool["num_threads"] == wanted for pool in openblas)


def test_a_users_own_setting_wins():
    code = "import os, worker.engine; print(os.environ['KMP_BLOCKTIME'], os.environ['OMP_WAIT_POLICY'])"
    env = dict(os.environ, KMP_BLOCKTIME="50", OMP_WAIT_POLICY="ACTIVE")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["50", "ACTIVE"]
