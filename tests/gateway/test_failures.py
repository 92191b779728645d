"""Failure behaviour: the head's connection drops mid-sequence, the gateway dies, a token is missing."""

from __future__ import annotations

import os
import subprocess
import time

import pytest

from hardware_gateway.config import DEVELOPMENT_TOKEN, GatewaySettings
from hardware_gateway.errors import ConfigError
from hardware_gateway.register_map import DEFAULT_REGISTER_MAP_PATH, load_register_map
from tests.gateway.conftest import CLI, REPO, GatewayProcess, HeadProcess, free_port, wait_until
from worker.cli.main import main


def test_connection_dropped_mid_sequence_is_reported_stops_the_sequence_and_reconnects(tmp_path):
    head = HeadProcess(free_port(), tmp_path / "head.log").start()
    gateway = GatewayProcess(head.port, tmp_path / "audit.jsonl").start()
    try:
        gateway.wait_connected()
        frames = [[10.0 * (i % 2)] for i in range(90)]  # 3 s at 30 Hz
        response = gateway.http.post(
            "/api/sequence", json={"actuators": ["jaw_open"], "frames": frames, "rate_hz": 30}
        )
        assert response.status_code == 202, response.text
        wait_until(lambda: gateway.status()["sequence"]["frame"] >= 10, 3, "the sequence to play")
        head.kill()
        lost_at = time.monotonic()
        status = wait_until(
            lambda: (s := gateway.status())["connected"] is False and s, 2, "the loss reported"
        )
        assert time.monotonic() - lost_at < 1.0
        assert "head_disconnected" in status["faults"] and "lost the head" in status["lost_reason"]
        status = wait_until(
            lambda: (s := gateway.status())["sequence"]["state"] == "aborted" and s, 1, "abort"
        )
        stopped_at_frame = status["sequence"]["frame"]
        assert stopped_at_frame < 89 and "lost the head" in status["sequence"]["reason"]
        refused = gateway.http.put("/api/pose", json={"values": {"jaw_open": 5.0}})
        assert refused.status_code == 503 and refused.json()["code"] == "head_disconnected"

        head = HeadProcess(
            head.port, tmp_path / "head.log"
        ).start()  # the controller comes back on the same address
        status = gateway.wait_connected(timeout_s=3.0)  # backoff capped at GATEWAY_RECONNECT_MAX_S=0.4
        assert status["reconnects"] == 1 and status["faults"] == []
        time.sleep(0.2)
        assert gateway.status()["sequence"] == {
            **status["sequence"],
            "frame": stopped_at_frame,
        }  # not resumed
        assert gateway.http.put("/api/pose", json={"values": {"jaw_open": 5.0}}).status_code == 200
        wait_until(
            lambda: abs(gateway.status()["actual"]["jaw_open"] - 5.0) < 0.01, 3, "motion after reconnect"
        )
        audit = [entry["command"] for entry in gateway.http.get("/api/audit").json()]
        assert audit.count("link_up") == 2 and "link_lost" in audit
    finally:
        gateway.kill()
        head.kill()


def test_gateway_killed_head_reaches_safe_state_within_the_watchdog_timeout(tmp_path, head_thread):
    register_map = load_register_map()
    gateway = GatewayProcess(head_thread.port, tmp_path / "audit.jsonl").start()
    try:
        gateway.wait_connected()
        assert gateway.http.put("/api/pose", json={"values": {"jaw_open": 20.0}}).status_code == 200
        wait_until(lambda: head_thread.head.snapshot().actual["jaw_open"] > 19.9, 3, "the jaw to open")
        assert head_thread.head.snapshot().heartbeat_alive
    finally:
        gateway.kill()
    killed_at = time.monotonic()
    state = wait_until(
        lambda: (s := head_thread.head.snapshot()).safe_state and s, 2, "the head's safe state"
    )
    tripped_after_s = state.time_s - killed_at
    timeout_s, period_s = register_map.watchdog_timeout_s, register_map.heartbeat_period_s
    # The last beat came about one period before the kill; the head checks every 10 ms. The margins
    # allow for a loaded machine (a late beat, a late tick), not for a missing watchdog.
    assert timeout_s - 2 * period_s <= tripped_after_s <= timeout_s + 0.25
    assert state.watchdog_tripped and not state.enabled
    # Safe state = every actuator back to rest (first-order, 50 ms time constant).
    wait_until(lambda: head_thread.head.snapshot().actual["jaw_open"] < 0.05, 1.0, "the jaw back at rest")

    # A restarted gateway finds the watchdog fault latched: poses are refused until an explicit reset.
    gateway = GatewayProcess(head_thread.port, tmp_path / "audit2.jsonl").start()
    try:
        status = gateway.wait_connected()
        assert "head_watchdog_tripped" in status["faults"]
        refused = gateway.http.put("/api/pose", json={"values": {"jaw_open": 5.0}})
        assert refused.status_code == 409 and refused.json()["code"] == "head_fault"
        assert head_thread.head.snapshot().actual["jaw_open"] < 0.05
        assert gateway.http.post("/api/reset").status_code == 200
        assert gateway.http.put("/api/pose", json={"values": {"jaw_open": 5.0}}).status_code == 200
        wait_until(lambda: abs(head_thread.head.snapshot().actual["jaw_open"] - 5.0) < 0.01, 3, "motion")
    finally:
        gateway.kill()


def test_a_missing_token_is_refused_outside_development_mode():
    with pytest.raises(ConfigError, match="GATEWAY_TOKEN is not set"):
        GatewaySettings(_env_file=None, token=None).effective_token()
    assert GatewaySettings(mode="development", token=None).effective_token() == DEVELOPMENT_TOKEN
    with pytest.raises(ConfigError, match="non-loopback"):
        GatewaySettings(mode="demo", token=None, host="0.0.0.0").effective_token()
    env = {k: v for k, v in os.environ.items() if not k.startswith("GATEWAY_")}
    result = subprocess.run(
        [*CLI, "gateway", "--head", "127.0.0.1:5020", "--port", str(free_port())],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and "GATEWAY_TOKEN is not set" in result.stderr


@pytest.mark.parametrize("head", ["localhost", "127.0.0.1:notaport", ":5020", "127.0.0.1:70000"])
def test_bad_head_address_is_one_line_exit_2(head, capsys, monkeypatch):
    monkeypatch.setenv("GATEWAY_TOKEN", "x")
    assert main(["gateway", "--head", head]) == 2
    error = capsys.readouterr().err
    assert "--head must be HOST:PORT" in error and error.strip().count("\n") == 0


def test_a_head_that_refuses_the_map_is_reported_apart_from_a_dead_link(tmp_path, head_thread):
    """The controller answers ILLEGAL ADDRESS for registers its map lacks: a reply, not a lost link."""
    wrong_map = tmp_path / "wrong.toml"
    text = DEFAULT_REGISTER_MAP_PATH.read_text()
    # jaw_open's command and actual position moved to address 110, which the head does not serve.
    text = text.replace("address = 12\nactual_address = 12", "address = 110\nactual_address = 110")
    wrong_map.write_text(text)
    gateway = GatewayProcess(
        head_thread.port, tmp_path / "audit.jsonl", extra_env={"GATEWAY_REGISTER_MAP": str(wrong_map)}
    ).start()
    try:
        status = wait_until(lambda: (s := gateway.status())["link_error"] and s, 5, "the connect attempt")
        assert not status["connected"]
        assert "head refused" in status["link_error"] and "110" in status["link_error"]
    finally:
        gateway.kill()


def test_simulated_head_on_a_taken_port_is_one_line_exit_2(head_thread, capsys):
    assert main(["simulated-head", "--port", str(head_thread.port)]) == 2
    assert "cannot listen on" in capsys.readouterr().err


def test_an_estop_survives_a_gateway_restart(tmp_path):
    # The latch lived only in memory: a gateway restarted after an e-stop (its head power-cycled, or
    # the e-stop never delivered) came up unlatched and accepted poses. It is kept on disk now, and a
    # restarted gateway comes up latched and tells the head before anything else.
    from hardware_gateway.simulated_head import SimulatedHead, SimulatedHeadThread

    env = {"GATEWAY_ESTOP_LATCH": str(tmp_path / "estop.json")}
    head = SimulatedHeadThread(SimulatedHead(load_register_map()), port=free_port()).start()
    gateway = GatewayProcess(head.port, tmp_path / "audit.jsonl", extra_env=env).start()
    try:
        gateway.wait_connected()
        assert gateway.http.post("/api/estop").status_code == 200
    finally:
        gateway.kill()
        head.stop()
    head = SimulatedHeadThread(SimulatedHead(load_register_map()), port=free_port()).start()  # no e-stop
    try:
        gateway = GatewayProcess(head.port, tmp_path / "audit2.jsonl", extra_env=env).start()
        try:
            status = gateway.wait_connected()
            assert status["estop_latched"] and "before a restart" in status["estop_source"], status
            refused = gateway.http.put("/api/pose", json={"values": {"jaw_open": 5.0}})
            assert refused.status_code == 409 and refused.json()["code"] == "estop_latched"
            wait_until(lambda: head.head.snapshot().estop, 2, "the e-stop written to the new head")
            assert gateway.http.post("/api/reset").status_code == 200
        finally:
            gateway.kill()
        # The killed gateway's silence trips the head's watchdog: waited for, so that the next reset
        # does not race it.
        wait_until(lambda: head.head.snapshot().watchdog_tripped, 3, "the head's watchdog")
        gateway = GatewayProcess(head.port, tmp_path / "audit3.jsonl", extra_env=env).start()
        try:
            status = gateway.wait_connected()
            assert not status["estop_latched"], status  # the reset cleared it on disk too
            # The watchdog fault needs its own reset (as in the watchdog test above), once the new
            # gateway's heartbeat reaches the head.
            wait_until(lambda: head.head.snapshot().heartbeat_alive, 3, "the new gateway's heartbeat")
            reset = gateway.http.post("/api/reset")
            assert reset.status_code == 200, reset.text
            assert gateway.http.put("/api/pose", json={"values": {"jaw_open": 5.0}}).status_code == 200
        finally:
            gateway.kill()
    finally:
        head.stop()
