"""Spreading per-pose work beyond this process.

An optimization's per-pose work (each pose's equilibrium and sensitivities at a trial point, each
expression's forward simulation and error maps for the report) is independent from pose to pose.
Given a `Spread`, the design code hands such a batch to it instead of running it here; the service's
workers implement one (worker/tasks/spread.py) so that idle workers, on this machine or others, take
a share. Without one, the batch runs here (or in the optimizer's own `workers` processes), as it
always did; `LocalSpread` is that local default as a `Spread`. A `CountingSpread` also says how it
shared the work, and the results record it (`pose_evaluations`).
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Protocol, TypeVar, runtime_checkable

import numba

T = TypeVar("T")


class Spread(Protocol):
    """`map(function, shared, items)` returns `[function(shared, *item) for item in items]`, in order,
    computed wherever the implementation likes, this process included. `function` is a module-level
    function (sent by reference), `shared` an object many calls share (sent once, however many batches
    name it), each item a tuple of picklable values; an exception is raised here, as a local call
    would raise it."""

    def map(self, function: Callable[..., T], shared: Any, items: list[tuple]) -> list[T]: ...


@runtime_checkable
class CountingSpread(Spread, Protocol):
    """A `Spread` that counts where its items ran: `counts()` gives {"here": items computed in this
    process, "elsewhere": by others, "waited_s": time spent waiting for them}."""

    def counts(self) -> dict[str, float]: ...


def pose_evaluations(spread: Spread | None) -> dict[str, float] | None:
    """How `spread` shared the per-pose work, for a result's `pose_evaluations`: its counts when it
    keeps them and computed anything, else None (no spread, or one that runs everything here)."""
    if not isinstance(spread, CountingSpread):
        return None
    counts = spread.counts()
    return counts if counts["here"] + counts["elsewhere"] > 0 else None


class LocalSpread:
    """A `Spread` on this machine: in this process (workers=1), else in `workers` spawned processes.
    The pool lives until `close` (or the end of a `with` block) and is started again only when a
    call names another `shared` object, so a caller may map in small batches (to report progress)
    without paying each process's start (imports, numba's compilation: about 30 s) per batch."""

    def __init__(self, workers: int = 1) -> None:
        self.workers = max(1, int(workers))
        self._pool: ProcessPoolExecutor | None = None
        self._shared_id: int | None = None

    def map(self, function: Callable[..., T], shared: Any, items: list[tuple]) -> list[T]:
        if self.workers == 1 or len(items) < 2:
            return [function(shared, *item) for item in items]
        if self._pool is None or self._shared_id != id(shared):
            self.close()
            self._pool = ProcessPoolExecutor(
                max_workers=self.workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_local_worker,
                initargs=(shared,),
            )
            self._shared_id = id(shared)
        return list(self._pool.map(_call_local, [(function, item) for item in items]))

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool, self._shared_id = None, None

    def __enter__(self) -> LocalSpread:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


_LOCAL_SHARED: Any = None


def _init_local_worker(shared: Any) -> None:
    global _LOCAL_SHARED
    start_pool_worker()
    _LOCAL_SHARED = shared


def _call_local(job: tuple[Callable[..., Any], tuple]) -> Any:
    function, item = job
    return function(_LOCAL_SHARED, *item)


def start_pool_worker() -> None:
    """What every pool worker of the design code does first: end with its parent, and compute on one
    thread (the processes already share out the cores)."""
    exit_with_parent()
    numba.set_num_threads(1)


def exit_with_parent(poll_s: float = 1.0) -> None:
    """In a pool worker: end this process once its parent is gone. A pool's workers notice a dead
    parent only between tasks, and one pose can compute for minutes; a killed CLI or worker job must
    not leave them running."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()
