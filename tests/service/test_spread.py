"""`CelerySpread`, the step side and the helper side, against a private real Redis: results come back in
order whoever computes them; a helper takes items the step has not claimed; a helper that dies (its
claim left to expire) or whose call fails (its claim given back) costs the step time, never a result;
with Redis away the step computes everything itself; the exchange folder is removed at the end."""

from __future__ import annotations

import functools
import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import redis

from tests.service.spread_items import slow_in_a_helper
from tests.service.stack import RedisServer, private_stack
from worker.tasks import spread as spread_module
from worker.tasks.spread import CelerySpread, spread_item


def scaled(shared: dict, value: float, delay_s: float = 0.0) -> float:
    """The batch function: module level, as the engine's are (sent by reference)."""
    time.sleep(delay_s)
    if value < 0:
        raise ValueError(f"negative value {value}")
    return shared["factor"] * value


@pytest.fixture()
def private_redis(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    """Both sides claim in a Redis of their own. The step's offers (Celery messages, which the
    integration test in test_kinds sends to real workers) are recorded in `OFFERS` instead."""
    server = RedisServer(tmp_path / "redis")
    server.start()
    monkeypatch.setattr(spread_module, "_redis", lambda: redis.Redis.from_url(server.url))
    monkeypatch.setattr(spread_module, "exchange_root", lambda: tmp_path / "exchange")
    monkeypatch.setattr(spread_module, "CLAIM_TTL_S", 1)
    OFFERS.clear()
    try:
        yield server.url
    finally:
        server.stop()


OFFERS: list[tuple[str, int, int]] = []


def new_spread(tmp_path: Path) -> CelerySpread:
    return CelerySpread(tmp_path / "exchange", send=lambda *offer: OFFERS.append(offer))


def helper(run: str, batch: int, order: list[int], timeout_s: float = 10) -> threading.Thread:
    """Another worker: takes the items of `order` as their messages would reach it."""

    def work() -> None:
        folder = spread_module.exchange_root() / run
        deadline = time.monotonic() + timeout_s
        while not (folder / f"{batch}-{order[0]}-in.pkl").exists() and time.monotonic() < deadline:
            time.sleep(0.005)
        for index in order:
            spread_item(run, batch, index)

    thread = threading.Thread(target=work, daemon=True)
    thread.start()
    return thread


def within(timeout_s: float, call):  # type: ignore[no-untyped-def]
    """`call()`'s value, failing (not hanging) if it takes longer than `timeout_s`."""
    box: list = []
    thread = threading.Thread(target=lambda: box.append(call()), daemon=True)
    thread.start()
    thread.join(timeout_s)
    assert box, f"still waiting after {timeout_s} s"
    return box[0]


def test_alone_the_step_computes_every_item_in_order(private_redis: str, tmp_path: Path) -> None:
    spread = new_spread(tmp_path)
    shared = {"factor": 2.0}
    assert spread.map(scaled, shared, [(1.0,), (2.0,), (3.0,)]) == [2.0, 4.0, 6.0]
    assert OFFERS == [(spread.run, 1, 0), (spread.run, 1, 1), (spread.run, 1, 2)]
    assert spread.map(scaled, shared, [(5.0,), (6.0,)]) == [10.0, 12.0]
    assert spread.counts() == {"here": 5, "elsewhere": 0, "waited_s": pytest.approx(0.0, abs=0.1)}
    assert len(list(spread.dir.glob("shared-*.pkl"))) == 1, "a shared object is written once"
    spread.close()
    assert not any((tmp_path / "exchange").iterdir())


def test_a_new_attempt_removes_what_a_killed_one_left(private_redis: str, tmp_path: Path) -> None:
    killed = CelerySpread(tmp_path / "exchange", send=lambda *offer: None, name="7-main")
    killed.map(scaled, {"factor": 1.0}, [(1.0,)])  # ... and its worker dies: close() never runs
    other_step = new_spread(tmp_path)
    again = CelerySpread(tmp_path / "exchange", send=lambda *offer: None, name="7-main")
    assert not killed.dir.exists() and again.dir.exists() and other_step.dir.exists()
    again.close()
    other_step.close()


def test_a_helper_takes_the_items_the_step_has_not_reached(private_redis: str, tmp_path: Path) -> None:
    spread = new_spread(tmp_path)
    items = [(float(v), 0.2) for v in range(6)]
    other = helper(spread.run, 1, order=[5, 4, 3, 2, 1, 0])
    assert spread.map(scaled, {"factor": 3.0}, items) == [3.0 * v for v in range(6)]
    other.join(5)
    counts = spread.counts()
    assert counts["here"] + counts["elsewhere"] == 6 and counts["elsewhere"] >= 2, counts
    spread.close()


def test_a_dead_helpers_item_is_computed_by_the_step(private_redis: str, tmp_path: Path) -> None:
    spread = new_spread(tmp_path)
    # a helper claimed item 1 of the coming batch and died: nobody refreshes its claim
    spread.redis.set(spread_module._claim_key(spread.run, 1, 1), "helper", ex=1)
    started = time.perf_counter()
    results = within(10, lambda: spread.map(scaled, {"factor": 1.0}, [(1.0,), (2.0,), (3.0,)]))
    assert results == [1.0, 2.0, 3.0]
    assert time.perf_counter() - started >= 0.9, "the step waited for the claim to expire"
    assert spread.counts()["here"] == 3
    spread.close()


def test_a_failing_item_is_raised_by_the_step(private_redis: str, tmp_path: Path) -> None:
    spread = new_spread(tmp_path)
    claim = spread_module._claim_key(spread.run, 1, 2)
    claimed_after_failure: list[int] = []

    def failing_helper() -> None:
        folder = spread.dir
        while not (folder / "1-2-in.pkl").exists():
            time.sleep(0.005)
        spread_item(spread.run, 1, 2)  # its call raises: it must give the item back
        claimed_after_failure.append(int(spread.redis.exists(claim)))

    other = threading.Thread(target=failing_helper, daemon=True)
    other.start()
    with pytest.raises(ValueError, match="negative value -1"):
        spread.map(scaled, {"factor": 1.0}, [(1.0, 0.5), (2.0, 0.5), (-1.0,)])
    other.join(5)
    assert claimed_after_failure == [0], "the helper gave its claim back at once"
    spread.close()


def test_with_redis_away_the_step_computes_everything(tmp_path: Path) -> None:
    from tests.service.stack import free_port

    def broker_away(*_offer: object) -> None:
        OFFERS.append(_offer)  # type: ignore[arg-type]
        raise ConnectionError("broker away")

    OFFERS.clear()
    away = redis.Redis.from_url(f"redis://127.0.0.1:{free_port()}/0", socket_connect_timeout=1)
    spread = CelerySpread(tmp_path / "exchange", client=away, send=broker_away)
    assert spread.map(scaled, {"factor": 2.0}, [(1.0,), (2.0,)]) == [2.0, 4.0]
    assert spread.map(scaled, {"factor": 2.0}, [(3.0,)]) == [6.0]
    assert spread.counts()["here"] == 3
    assert len(OFFERS) == 1, "after a refused offer the step stops offering for a while"
    spread.close()


class Planted:
    """What someone who can write a file and send a message would plant: unpickling it runs code."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (Path.touch, (self.marker,))


def test_helper_unpickles_only_what_a_step_wrote(private_redis: str, tmp_path: Path) -> None:
    """A message naming a planted file (or a folder outside the exchange) runs nothing: items carry
    the service's signature, and run names are checked before any path is built from them."""
    import pickle

    marker = tmp_path / "ran"
    run = "7-pose_0+" + "0" * 32
    folder = spread_module.exchange_root() / run
    folder.mkdir(parents=True)
    (folder / "0-0-in.pkl").write_bytes(pickle.dumps(Planted(marker)))
    spread_item(run, 0, 0)
    assert not marker.exists(), "an unsigned item was unpickled"
    outside = tmp_path / ("x+" + "0" * 32)
    outside.mkdir()
    (outside / "0-0-in.pkl").write_bytes(pickle.dumps(Planted(marker)))
    for hostile in (f"../{outside.name}", str(outside), "..", ""):
        spread_item(hostile, 0, 0)
    assert not marker.exists(), "a run name led out of the exchange folder"


@pytest.mark.integration
def test_a_helper_past_the_item_time_limit_gives_the_item_back(tmp_path: Path, monkeypatch) -> None:
    # A real worker takes item 1 while the step computes item 0; at its 1 s limit it gives the item
    # back (it held it, refreshing its claim, for as long as the item took: the step waited for it).
    from kombu import Connection

    from backend.core.config import get_settings

    env = {"FACECLONING_SPREAD_ITEM_TIME_LIMIT_S": "1", "FACECLONING_TIME_LIMIT_GRACE_S": "5"}
    with private_stack("sqlite", tmp_path, env) as stack:
        stack.bootstrap_admin()  # the worker's recovery loop reads the database
        worker = stack.start_worker()
        stack.wait_worker_ready(worker)
        here = {**env, "FACECLONING_DATA_DIR": str(tmp_path), "REDIS_URL": stack.redis.url}
        for name, value in here.items():
            monkeypatch.setenv(name, value)
        get_settings.cache_clear()
        connection = Connection(stack.redis.url)
        try:
            spread = CelerySpread(
                tmp_path / "exchange",
                client=redis.Redis.from_url(stack.redis.url),
                send=functools.partial(spread_module._offer, connection=connection),
                name="7-slow",
            )
            started = time.monotonic()
            shared = {"step_pid": os.getpid(), "claimed": str(tmp_path / "claimed")}
            results = within(60, lambda: spread.map(slow_in_a_helper, shared, [(0,), (1,)]))
            elapsed = time.monotonic() - started
            spread.close()
        finally:
            connection.release()
            get_settings.cache_clear()
        assert results == [0, 10]
        # Both items computed by the step itself: the helper's was given back, not lost. (How long
        # that took depends on the machine's load; within() above is the hang guard.)
        assert spread.counts()["here"] == 2, (spread.counts(), elapsed)
        log = worker.log_path.read_text()  # type: ignore[attr-defined]
        assert "Soft time limit (1" in log and "facecloning.spread_item" in log, log[-2000:]
        assert worker.poll() is None  # the helper lives on
