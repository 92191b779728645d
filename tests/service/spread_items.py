"""Batch functions for the spread tests that real workers run: imported by this module's own name,
which a worker can import too (pytest may name a test module otherwise)."""

from __future__ import annotations

import os
import time


def slow_in_a_helper(shared: dict, index: int) -> int:
    """The step computes item 0 in 3 s and item 1 at once; a helper would take a minute on either."""
    if os.getpid() != shared["step_pid"]:
        time.sleep(60)
    elif index == 0:
        time.sleep(3)
    return 10 * index
