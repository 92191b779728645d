"""Batch functions for the spread tests that real workers run: imported by this module's own name,
which a worker can import too (pytest may name a test module otherwise)."""

from __future__ import annotations

import os
import time
from pathlib import Path


def slow_in_a_helper(shared: dict, index: int) -> int:
    """A helper would take a minute on either item, and says it has one (shared["claimed"], a file);
    the step computes item 1 at once and item 0 only once a helper holds item 1 (at most 25 s), so
    the helper's claim does not depend on how fast it picked up the offer."""
    if os.getpid() != shared["step_pid"]:
        Path(shared["claimed"]).touch()
        time.sleep(60)
    elif index == 0:
        deadline = time.monotonic() + 25.0
        while not Path(shared["claimed"]).exists() and time.monotonic() < deadline:
            time.sleep(0.05)
    return 10 * index
