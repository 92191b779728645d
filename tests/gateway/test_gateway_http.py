"""The gateway over HTTP against the simulated head: round trip, wire compatibility, safety, auth.

The gateway runs as its own process; the head's own record (its decoded registers and its write log)
and Debian's mbpoll are the independent witnesses of what reached the wire.
"""

from __future__ import annotations

import json
import time

import httpx
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect as ws_connect

from tests.gateway.conftest import TOKEN, mbpoll, wait_until

FLOAT_HOLDING, FLOAT_INPUT, COIL, DISCRETE = "4:float", "3:float", "0", "1"


def settle(gateway, timeout_s: float = 3.0) -> dict:
    """Wait until the slew limiter has delivered the whole target; returns the status."""
    return wait_until(
        lambda: (s := gateway.status())["commanded"] == s["target"] and s, timeout_s, "commanded"
    )


def test_round_trip_pose_converges_and_status_reads_back(rig, gateway):
    head, _ = rig
    pose = {"jaw_open": 10.0, "cheek_left_raise": 3.25, "brow_inner_left_raise": -2.5}
    response = gateway.http.put("/api/pose", json={"values": pose})
    assert response.status_code == 200, response.text
    assert response.json()["clamped"] == []
    settle(gateway)
    status = wait_until(
        lambda: (
            (s := gateway.status())["actual"]
            and all(abs(s["actual"][n] - v) < 0.01 for n, v in pose.items())
            and s
        ),
        3,
        "actual positions converging to the pose",
    )
    assert status["head"]["enabled"] and not status["head"]["safe_state"] and status["faults"] == []
    assert all(abs(head.head.snapshot().actual[n] - v) < 0.01 for n, v in pose.items())


def test_mbpoll_reads_exactly_the_floats_the_gateway_wrote(rig, gateway, register_map):
    head, _ = rig
    pose = {
        "mouth_corner_left_pull": 7.5,
        "jaw_open": 12.125,
        "lower_lip_lower": -3.75,
        "cheek_right_raise": 0.5,
    }
    assert gateway.http.put("/api/pose", json={"values": pose}).status_code == 200
    status = settle(gateway)
    words = mbpoll(head.port, FLOAT_HOLDING, 0, count=len(register_map.actuators))
    by_address = {a.address: a.name for a in register_map.actuators}
    assert {by_address[address]: float(text) for address, text in words.items()} == status["commanded"]
    for name, value in pose.items():
        assert status["commanded"][name] == value
    # The actual positions mbpoll reads from the input registers are the head's, converging to the pose.
    wait_until(
        lambda: all(abs(head.head.snapshot().actual[n] - v) < 1e-3 for n, v in pose.items()), 3, "motion"
    )
    actual = mbpoll(head.port, FLOAT_INPUT, register_map.actuator("jaw_open").actual_address)
    assert float(actual[12]) == pytest.approx(12.125, abs=1e-3)


def test_gateway_reads_the_floats_mbpoll_wrote(rig, gateway, register_map):
    head, _ = rig
    brow = register_map.actuator("brow_inner_left_raise")  # address 14, and brow_inner_right at 16
    mbpoll(head.port, FLOAT_HOLDING, brow.address, write=["1.5", "-2.75"])
    status = wait_until(
        lambda: (s := gateway.status())["readback"]["brow_inner_right_raise"] == -2.75 and s, 2, "readback"
    )
    assert status["readback"]["brow_inner_left_raise"] == 1.5
    # The head moves to what mbpoll commanded, and the gateway reports it as the actual position.
    wait_until(lambda: abs(gateway.status()["actual"]["brow_inner_right_raise"] + 2.75) < 0.01, 3, "actual")


def test_out_of_range_values_are_clamped_on_the_wire(rig, gateway):
    head, _ = rig
    response = gateway.http.put("/api/pose", json={"values": {"jaw_open": 100.0, "upper_lip_raise": -40}})
    assert response.status_code == 200
    assert sorted(response.json()["clamped"]) == ["jaw_open", "upper_lip_raise"]
    settle(gateway)
    assert float(mbpoll(head.port, FLOAT_HOLDING, 12)[12]) == 25.0
    assert float(mbpoll(head.port, FLOAT_HOLDING, 8)[8]) == -4.0
    assert head.head.snapshot().faults == 0  # the head never saw a value outside its limits
    audit = gateway.http.get("/api/audit", params={"limit": 1}).json()[-1]
    assert (audit["command"], audit["accepted"], sorted(audit["clamped"])) == (
        "pose",
        True,
        ["jaw_open", "upper_lip_raise"],
    )
    assert audit["requested"]["jaw_open"] == 100.0 and audit["source"].startswith("operator@127.0.0.1:")


@pytest.mark.parametrize(
    ("body", "code"),
    [
        ('{"values": {"jaw_open": NaN}}', "not_finite"),
        ('{"values": {"jaw_open": Infinity}}', "not_finite"),
        ('{"values": {"jaw_open": null}}', "not_a_number"),
        ('{"values": {"nose_wiggle": 1.0}}', "unknown_actuator"),
        ('{"values": {}}', "empty_pose"),
        ('{"vals": {"jaw_open": 1.0}}', "invalid_request"),
    ],
)
def test_bad_poses_are_refused_and_nothing_is_written(rig, gateway, body, code):
    head, _ = rig
    writes_before = len(head.head.write_log)
    response = gateway.http.put("/api/pose", content=body, headers={"Content-Type": "application/json"})
    assert response.status_code == 422, response.text
    assert response.json()["code"] == code
    time.sleep(0.05)
    assert len(head.head.write_log) == writes_before
    assert float(mbpoll(head.port, FLOAT_HOLDING, 12)[12]) == 0.0
    audit = gateway.http.get("/api/audit", params={"limit": 1}).json()
    if code != "invalid_request":  # a body that is not a pose request never reaches the controller
        assert audit[-1]["command"] == "pose" and not audit[-1]["accepted"] and audit[-1]["code"] == code


def test_sequences_with_wrong_lengths_or_nan_are_refused(gateway):
    frames = [[1.0, 2.0], [1.0]]
    response = gateway.http.post(
        "/api/sequence", json={"actuators": ["jaw_open", "cheek_left_raise"], "frames": frames, "rate_hz": 30}
    )
    assert response.status_code == 422 and response.json()["code"] == "wrong_length"
    response = gateway.http.post(
        "/api/sequence",
        content='{"actuators": ["jaw_open"], "frames": [[1.0], [NaN]], "rate_hz": 30}',
        headers={"Content-Type": "application/json"},
    )
    assert response.status_code == 422 and response.json()["code"] == "not_finite"
    response = gateway.http.post(
        "/api/sequence",
        content='{"actuators": ["jaw_open"], "frames": [[1.0], [2.0]], "times_s": [0.0, NaN]}',
        headers={"Content-Type": "application/json"},
    )
    assert response.status_code == 422 and response.json()["code"] == "not_finite"
    response = gateway.http.post("/api/sequence", json={"frames": [[0.0] * 12], "rate_hz": 30})
    assert response.status_code == 422 and response.json()["code"] == "wrong_length"


def test_stale_commands_are_refused(gateway):
    response = gateway.http.put(
        "/api/pose", json={"values": {"jaw_open": 5.0}, "issued_at_s": time.time() - 5}
    )
    assert response.status_code == 409 and response.json()["code"] == "stale"
    response = gateway.http.post(
        "/api/sequence",
        json={"actuators": ["jaw_open"], "frames": [[1.0]], "rate_hz": 30, "start_at_s": time.time() - 5},
    )
    assert response.status_code == 409 and response.json()["code"] == "stale"
    response = gateway.http.put("/api/pose", json={"values": {"jaw_open": 5.0}, "issued_at_s": time.time()})
    assert response.status_code == 200


def test_slew_limit_holds_over_a_sequence(rig, gateway, register_map):
    """A square wave 0 <-> max at 20 Hz: every write the head received respects max_rate_per_s."""
    head, _ = rig
    names = ["jaw_open", "mouth_corner_left_pull"]
    rates = {n: register_map.actuator(n).max_rate_per_s for n in names}
    high = [register_map.actuator(n).max for n in names]
    frames = ([high] * 6 + [[0.0, 0.0]] * 6) * 3  # 0.3 s at the top, 0.3 s at the bottom
    head.head.write_log.clear()
    response = gateway.http.post("/api/sequence", json={"actuators": names, "frames": frames, "rate_hz": 20})
    assert response.status_code == 202, response.text
    wait_until(lambda: gateway.status()["sequence"]["state"] == "finished", 5, "the sequence to finish")
    log = list(head.head.write_log)
    assert len(log) > 50
    control_period_s = 0.01  # GATEWAY_CONTROL_PERIOD_S default; a write moves at most rate * 2 periods
    for name in names:
        values = [command[name] for _, command in log]
        steps = [abs(b - a) for a, b in zip(values, values[1:], strict=False)]
        assert max(steps) <= rates[name] * 2 * control_period_s + 1e-5, name
        assert max(values) == register_map.actuator(name).max  # the limit delays the motion, never caps it
        # Over any window of >= 0.1 s at the head, the command moved no faster than the rate. The gateway
        # sends a write only after the previous one was answered, so between head arrivals i and j its
        # steps add up to at most rate * (t_j - t_i + one capped dt of 2 control periods): exact, not a guess.
        for i, (t_a, a) in enumerate(log):
            for t_b, b in log[i + 1 :]:
                if t_b - t_a >= 0.1:
                    assert abs(b[name] - a[name]) <= rates[name] * (t_b - t_a + 2 * control_period_s) + 1e-5
                    break
    # Without the limiter the requested jumps would have been 25 deg in one write.
    assert (
        max(abs(b["jaw_open"] - a["jaw_open"]) for (_, a), (_, b) in zip(log, log[1:], strict=False)) < 25.0
    )


def test_estop_latches_until_reset(rig, gateway, register_map):
    head, _ = rig
    assert gateway.http.put("/api/pose", json={"values": {"jaw_open": 20.0}}).status_code == 200
    wait_until(lambda: head.head.snapshot().actual["jaw_open"] > 19.0, 3, "the jaw to open")
    response = gateway.http.post("/api/estop")
    assert response.status_code == 200 and response.json()["estop_latched"]
    wait_until(lambda: head.head.snapshot().actual["jaw_open"] < 0.05, 2, "the head to reach its safe state")
    assert mbpoll(head.port, DISCRETE, register_map.estop_input)[0] == "1"
    refused = gateway.http.put("/api/pose", json={"values": {"jaw_open": 5.0}})
    assert refused.status_code == 409 and refused.json()["code"] == "estop_latched"
    time.sleep(0.3)
    assert gateway.status()["estop_latched"]  # still latched: nothing but a reset clears it
    assert gateway.http.post("/api/reset").status_code == 200
    status = gateway.status()
    assert not status["estop_latched"] and status["commanded"]["jaw_open"] < 0.05  # resumes from where it is
    assert gateway.http.put("/api/pose", json={"values": {"jaw_open": 5.0}}).status_code == 200
    wait_until(lambda: abs(head.head.snapshot().actual["jaw_open"] - 5.0) < 0.01, 3, "motion after reset")


def test_estop_from_the_head_side_latches_in_the_gateway(rig, gateway, register_map):
    head, _ = rig
    mbpoll(head.port, COIL, register_map.estop_coil, write=["1"])  # a wired e-stop panel on the bus
    wait_until(lambda: gateway.status()["estop_latched"], 2, "the gateway to latch")
    assert gateway.status()["estop_source"] == "head"
    mbpoll(head.port, COIL, register_map.estop_coil, write=["0"])  # the panel is released...
    time.sleep(0.3)
    assert gateway.status()["estop_latched"]  # ...and the gateway stays latched
    assert gateway.http.put("/api/pose", json={"values": {"jaw_open": 5.0}}).status_code == 409
    assert gateway.http.post("/api/reset").status_code == 200
    assert gateway.http.put("/api/pose", json={"values": {"jaw_open": 5.0}}).status_code == 200


def test_requests_without_the_token_are_refused(rig, gateway):
    _, process = rig
    base = f"http://127.0.0.1:{process.port}"
    for method, path in [
        ("GET", "/api/status"),
        ("PUT", "/api/pose"),
        ("POST", "/api/estop"),
        ("POST", "/api/reset"),
        ("GET", "/api/register-map"),
        ("POST", "/api/sequence"),
    ]:
        for headers in ({}, {"Authorization": "Bearer wrong-token"}, {"Authorization": TOKEN}):
            response = httpx.request(method, base + path, headers=headers, json={"values": {"jaw_open": 1}})
            assert response.status_code == 401, (method, path, headers)
            assert response.json()["code"] == "unauthorized"
    assert not gateway.status()["estop_latched"]  # the refused e-stop did nothing
    for query in ("", "?token=wrong"):
        # Closing before accepting makes the server refuse the WebSocket handshake with HTTP 403.
        with pytest.raises(InvalidStatus) as refused:
            ws_connect(f"ws://127.0.0.1:{process.port}/api/ws{query}").close()
        assert refused.value.response.status_code == 403


def test_register_map_endpoint(gateway, register_map):
    body = gateway.http.get("/api/register-map").json()
    assert [a["name"] for a in body["actuators"]] == register_map.names
    jaw = body["actuators"][6]
    assert (
        jaw["name"],
        jaw["address"],
        jaw["type"],
        jaw["word_order"],
        jaw["scale"],
        jaw["min"],
        jaw["max"],
    ) == (
        "jaw_open",
        12,
        "float32",
        "big",
        1.0,
        0.0,
        25.0,
    )


def test_websocket_streams_actual_positions(rig, gateway):
    _, process = rig
    assert gateway.http.put("/api/pose", json={"values": {"cheek_left_raise": 6.0}}).status_code == 200
    seen = []
    with ws_connect(f"ws://127.0.0.1:{process.port}/api/ws?token={TOKEN}") as ws:
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline:
            message = json.loads(ws.recv(timeout=2))
            seen.append(message["actual"]["cheek_left_raise"])
            if abs(seen[-1] - 6.0) < 0.01:
                break
    assert len(seen) >= 3 and abs(seen[-1] - 6.0) < 0.01
    assert seen == sorted(seen)  # the first-order response approaches monotonically


def test_browser_origin_passes_the_cors_preflight_but_still_needs_the_token(rig):
    _, process = rig
    base = f"http://127.0.0.1:{process.port}"
    origin = "http://127.0.0.1:8000"  # the backend serving the browser app
    preflight = httpx.options(
        base + "/api/pose",
        headers={
            "Origin": origin,
            "Access-Control-Request-Method": "PUT",
            "Access-Control-Request-Headers": "authorization,content-type",
        },
    )
    assert preflight.status_code == 200 and preflight.headers["access-control-allow-origin"] == origin
    refused = httpx.options(
        base + "/api/pose", headers={"Origin": "http://evil.example", "Access-Control-Request-Method": "PUT"}
    )
    assert "access-control-allow-origin" not in refused.headers
    assert httpx.put(base + "/api/pose", headers={"Origin": origin}, json={"values": {}}).status_code == 401


def test_huge_or_endless_sequences_are_refused_and_the_heartbeat_keeps_ticking(rig, gateway):
    # Parsing a body of 10^6 frames on the gateway's event loop stalled the heartbeat (the head's
    # watchdog then drops it) and would delay an e-stop: the body is refused by its size before it
    # is read, and what fits is bounded in frames, duration and how far ahead it may start.
    head, _ = rig
    huge = json.dumps({"actuators": ["jaw_open"], "frames": [[1.0]] * 1_000_000, "rate_hz": 1000})
    response = gateway.http.post("/api/sequence", content=huge, headers={"Content-Type": "application/json"})
    assert response.status_code == 413 and response.json()["code"] == "too_large"
    many = {"actuators": ["jaw_open"], "frames": [[1.0]] * 100_000, "rate_hz": 1000}
    response = gateway.http.post("/api/sequence", json=many)
    assert response.status_code == 422 and response.json()["code"] == "too_many_frames"
    long = {"actuators": ["jaw_open"], "frames": [[1.0], [2.0]], "times_s": [0.0, 86_400.0]}
    response = gateway.http.post("/api/sequence", json=long)
    assert response.status_code == 422 and response.json()["code"] == "too_long"
    later = {"actuators": ["jaw_open"], "frames": [[1.0]], "rate_hz": 30, "start_at_s": time.time() + 3600}
    response = gateway.http.post("/api/sequence", json=later)
    assert response.status_code == 422 and response.json()["code"] == "too_far_ahead"
    state = head.head.snapshot()
    assert not state.watchdog_tripped and state.heartbeat_alive
    assert gateway.http.put("/api/pose", json={"values": {"jaw_open": 2.0}}).status_code == 200
