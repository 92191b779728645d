"""The engine's `Spread` over Celery: a step's per-pose work shared with whichever workers are free.

An optimization's per-pose work (engine design/spread.py) comes here as a batch: one function, one
object its calls share, one item per pose. `CelerySpread` offers every item to every worker as a
`spread_item` task and works through the batch itself too. Whoever claims an item first (a Redis key
set with NX and a short expiry, kept alive while it computes) computes it. So a second worker
process, on this machine or another, takes about half of every batch, and with no other worker free
the step runs the batch as it would alone: correctness never waits on anyone else. A helper that dies
stops refreshing its claim; the claim expires and the step computes that item itself. A helper whose
call raises gives its claim back, so the step computes the item and the error is raised where a
local call would raise it. If Redis is away, the step computes everything itself.

Redis carries only keys and ids. The shared objects (pickled once each), the items and the results are
files in the shared data directory's `exchange/<run>/`, written atomically and removed when the step
ends. They are read only by these workers, from that folder, which clients cannot write. Because a
message names the file a helper unpickles, anyone who could send one (whoever reaches Redis) could
otherwise make every worker run code: so a helper builds the path only from a run name of the form a
step makes, inside the exchange folder, and unpickles only files that carry an HMAC under the
service's secret key, which only a step (or a helper answering it) writes. Pickle stays, signed: the
items are engine callables and their state, which no plain data format carries.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import os
import pickle
import re
import shutil
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import redis

from backend.core.config import get_settings
from backend.names import inside
from worker.celery_app import app

SPREAD_ITEM = "facecloning.spread_item"
CLAIM_TTL_S = 15  # a claimer that stops refreshing (killed, cut off) loses its item this long after
POLL_S = 0.02
BATCH_TTL_S = 3600  # how long a finished batch's marker tells late messages they are stale
OFFER_BACKOFF_S = (
    60  # a broker that refused an offer is not asked again for this long (each try costs seconds)
)


def exchange_root() -> Path:
    return get_settings().exchange_dir


def _redis() -> redis.Redis:
    return redis.Redis.from_url(get_settings().redis_url, socket_timeout=5, socket_connect_timeout=5)


# `<job>-<step key>+<32 hex digits>`, as `CelerySpread` names a run: nothing a path can be built from
RUN_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,150}\+[0-9a-f]{32}$")
TAG_BYTES = hashlib.sha256().digest_size


def _tag(data: bytes) -> bytes:
    return hmac.new(get_settings().secret_key.encode(), data, hashlib.sha256).digest()


def _write(path: Path, value: Any) -> None:
    data = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
    partial = path.with_name(path.name + ".partial")
    with open(partial, "wb") as handle:
        handle.write(_tag(data))
        handle.write(data)
    os.replace(partial, path)  # readers see the whole file or none


def _read(path: Path) -> Any:
    """Unpickle a file `_write` wrote; UnpicklingError for any other (no signature, or a wrong one)."""
    blob = path.read_bytes()
    tag, data = blob[:TAG_BYTES], blob[TAG_BYTES:]
    if len(tag) != TAG_BYTES or not hmac.compare_digest(tag, _tag(data)):
        raise pickle.UnpicklingError(f"{path.name} does not carry this service's signature")
    return pickle.loads(data)


def _claim_key(run: str, batch: int, index: int) -> str:
    return f"facecloning:spread:{run}:{batch}:{index}"


def _done_key(run: str, batch: int) -> str:
    return f"facecloning:spread:{run}:{batch}:done"


@contextlib.contextmanager
def _kept_alive(client: redis.Redis, key: str) -> Iterator[None]:
    """Refresh a claim's expiry while the body computes."""
    stop = threading.Event()

    def refresh() -> None:
        while not stop.wait(CLAIM_TTL_S / 3):
            with contextlib.suppress(redis.RedisError):
                client.expire(key, CLAIM_TTL_S)

    threading.Thread(target=refresh, name=f"claim-{key}", daemon=True).start()
    try:
        yield
    finally:
        stop.set()


class CelerySpread:
    """The engine's `Spread` over Celery (module docstring). `name` names the step (`<job>-<key>`): a
    new attempt removes what an earlier one left. `here` and `elsewhere` count the items computed by
    this process and by other workers; `close()` removes the exchange folder."""

    def __init__(
        self,
        root: Path | None = None,
        client: redis.Redis | None = None,
        send: Callable[[str, int, int], object] | None = None,
        name: str = "step",
    ) -> None:
        root = root or exchange_root()
        # An earlier attempt of the same step (its worker killed) left its folder: nobody reads it now.
        for stale in root.glob(f"{name}+*"):  # "+": no step key holds one
            shutil.rmtree(stale, ignore_errors=True)
        self.run = f"{name}+{uuid.uuid4().hex}"
        self.dir = root / self.run
        self.dir.mkdir(parents=True)
        self.redis = client or _redis()
        self.send = send or _offer
        self.offer_after = 0.0  # after a failed offer, the step goes on alone for OFFER_BACKOFF_S
        self.batch = 0
        self.here = 0
        self.elsewhere = 0
        self.waited_s = 0.0  # time this step spent with nothing left to claim, waiting for helpers
        self._shared: dict[int, tuple[Any, str]] = {}  # id -> (the object, kept alive; its file name)

    def _shared_file(self, shared: Any) -> str:
        if id(shared) not in self._shared:
            name = f"shared-{len(self._shared)}.pkl"
            _write(self.dir / name, shared)
            self._shared[id(shared)] = (shared, name)
        return self._shared[id(shared)][1]

    def _claim(self, index: int) -> bool:
        try:
            return bool(
                self.redis.set(_claim_key(self.run, self.batch, index), "step", nx=True, ex=CLAIM_TTL_S)
            )
        except redis.RedisError:
            return True  # no one can claim anything now: compute it here

    def _here(self, function: Callable[..., Any], shared: Any, index: int, item: tuple) -> Any:
        with _kept_alive(self.redis, _claim_key(self.run, self.batch, index)):
            value = function(shared, *item)
        self.here += 1
        return value

    def map(self, function: Callable[..., Any], shared: Any, items: list[tuple]) -> list[Any]:
        self.batch += 1
        shared_name = self._shared_file(shared)
        for index, item in enumerate(items):
            _write(self.dir / f"{self.batch}-{index}-in.pkl", (function, shared_name, item))
        if time.monotonic() >= self.offer_after:
            try:
                for index in range(len(items)):
                    self.send(self.run, self.batch, index)
            except Exception:  # the broker is away: nobody else helps, and a new offer waits a while
                self.offer_after = time.monotonic() + OFFER_BACKOFF_S
        pending = object()
        results: list[Any] = [pending] * len(items)
        for index, item in enumerate(items):
            if self._claim(index):
                results[index] = self._here(function, shared, index, item)
        waiting_since = time.perf_counter()
        while any(result is pending for result in results):
            for index, item in enumerate(items):
                if results[index] is not pending:
                    continue
                done = self.dir / f"{self.batch}-{index}-out.pkl"
                if done.exists():
                    results[index] = _read(done)
                    self.elsewhere += 1
                elif self._claim(index):  # its helper went silent or gave it back
                    results[index] = self._here(function, shared, index, item)
            time.sleep(POLL_S)
        self.waited_s += time.perf_counter() - waiting_since
        with contextlib.suppress(redis.RedisError):
            self.redis.set(_done_key(self.run, self.batch), 1, ex=BATCH_TTL_S)
        for path in self.dir.glob(f"{self.batch}-*"):
            path.unlink(missing_ok=True)
        return results

    def counts(self) -> dict[str, float]:
        return {"here": self.here, "elsewhere": self.elsewhere, "waited_s": round(self.waited_s, 2)}

    def close(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)
        self.redis.close()


def _offer(run: str, batch: int, index: int, connection: object | None = None) -> None:
    """Offer one item to every worker. A helper past the soft limit gives the item back (the step
    computes it, under its own limit); one stuck in native code is killed at the hard limit, and its
    claim expires."""
    settings = get_settings()
    soft = settings.spread_item_time_limit_s
    spread_item.apply_async(
        args=[run, batch, index],
        expires=BATCH_TTL_S,
        retry=False,
        soft_time_limit=soft,
        time_limit=soft + settings.time_limit_grace_s,
        connection=connection,
    )


_shared_cache: dict[tuple[str, str], Any] = {}  # (run, file) -> object, in a helping worker (latest only)


@app.task(name=SPREAD_ITEM, acks_late=False, ignore_result=True)
def spread_item(run: str, batch: int, index: int) -> None:
    """Compute one item of another step's batch, unless it is taken, done or gone. Acknowledged on
    receipt: if this worker dies, the step computes the item itself."""
    if not (isinstance(run, str) and RUN_NAME.match(run)) or not all(
        type(number) is int and number >= 0 for number in (batch, index)
    ):
        return  # not a message a step sent
    folder = inside(exchange_root(), run)
    inputs = folder / f"{batch}-{index}-in.pkl"
    client = _redis()
    try:
        if client.exists(_done_key(run, batch)) or not inputs.exists():
            return
        key = _claim_key(run, batch, index)
        if not client.set(key, "helper", nx=True, ex=CLAIM_TTL_S):
            return
        with _kept_alive(client, key):
            function, shared_name, item = _read(inputs)
            if (run, shared_name) not in _shared_cache:
                _shared_cache.clear()
                _shared_cache[(run, shared_name)] = _read(folder / shared_name)
            try:
                value = function(_shared_cache[(run, shared_name)], *item)
            except Exception:  # its error, or its soft time limit (SoftTimeLimitExceeded)
                client.delete(key)  # give it back: the step computes it and raises the error itself
                return
            _write(folder / f"{batch}-{index}-out.pkl", value)
    except (OSError, EOFError, pickle.UnpicklingError, redis.RedisError):
        return  # the step ended under us (its folder removed) or Redis went away: the step copes
    finally:
        client.close()
