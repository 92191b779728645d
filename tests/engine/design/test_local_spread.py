"""`LocalSpread`, the local default `Spread`: the same answers in this process and in a pool, in
order, with one pool kept across calls that share an object."""

from __future__ import annotations

import numpy as np

from worker.engine.design.spread import LocalSpread


def test_local_spread_matches_local_calls_in_order():
    items = [(np.float64(v),) for v in range(5)]
    expected = [np.add(10.0, *item) for item in items]
    assert LocalSpread(1).map(np.add, 10.0, items) == expected
    with LocalSpread(2) as spread:
        shared = np.float64(10.0)
        assert spread.map(np.add, shared, items) == expected
        pool = spread._pool
        assert spread.map(np.add, shared, items[:2]) == expected[:2]
        assert spread._pool is pool  # the same shared object: no new processes
    assert spread._pool is None
