"""The gateway and the service's users, both running for real: a user calls the gateway with their own
API token (the browser needs no shared secret), the audit trail names them, and only an admin or the
gateway's operator token resets an e-stop; anyone may press one. A token the API does not know (or
with the API away) gets nothing."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from websockets.sync.client import connect as ws_connect

from hardware_gateway.register_map import load_register_map
from hardware_gateway.simulated_head import SimulatedHead, SimulatedHeadThread
from tests.gateway.conftest import GatewayProcess, free_port
from tests.service.stack import Stack

pytestmark = pytest.mark.integration
# Which database holds the users is not the point here.
ON_SQLITE = pytest.mark.parametrize("stack", ["sqlite"], indirect=True)


@pytest.fixture()
def head_and_gateway(stack: Stack, tmp_path: Path) -> Iterator[GatewayProcess]:
    head = SimulatedHeadThread(SimulatedHead(load_register_map()), port=free_port()).start()
    gateway = GatewayProcess(
        head.port, tmp_path / "audit.jsonl", extra_env={"GATEWAY_USERS_URL": f"{stack.url}/api/users/me"}
    ).start()
    try:
        gateway.wait_connected()
        yield gateway
    finally:
        gateway.kill()
        head.stop()


def client(gateway: GatewayProcess, token: str) -> httpx.Client:
    return httpx.Client(
        base_url=f"http://127.0.0.1:{gateway.port}", headers={"Authorization": f"Bearer {token}"}, timeout=5
    )


@ON_SQLITE
def test_users_call_the_gateway_and_only_admins_reset(stack: Stack, head_and_gateway: GatewayProcess) -> None:
    gateway = head_and_gateway
    name = "user-gw-" + str(free_port())
    with stack.client(stack.admin_token) as admin_api:
        created = admin_api.post("/api/users", json={"name": name})
    user_token = created.json()["token"]
    with client(gateway, user_token) as user, client(gateway, stack.admin_token) as admin:
        assert user.put("/api/pose", json={"values": {"jaw_open": 5.0}}).status_code == 200
        assert user.post("/api/estop").status_code == 200  # anyone may stop the head
        refused = user.post("/api/reset")
        assert refused.status_code == 403 and refused.json()["code"] == "forbidden", refused.text
        assert "only an admin" in refused.json()["detail"]
        assert gateway.status()["estop_latched"]  # still latched
        audit = gateway.http.get("/api/audit", params={"limit": 3}).json()
        assert [(a["command"], a["accepted"], a["source"].split("@")[0]) for a in audit] == [
            ("pose", True, name),
            ("estop", True, name),
            ("reset", False, name),
        ]
        assert gateway.status()["estop_source"].startswith(f"{name}@127.0.0.1:")
        reset = admin.post("/api/reset")
        assert reset.status_code == 200, reset.text
        assert gateway.http.get("/api/audit", params={"limit": 1}).json()[0]["source"].startswith("admin-")
        assert not gateway.status()["estop_latched"]
        with ws_connect(f"ws://127.0.0.1:{gateway.port}/api/ws?token={user_token}") as ws:
            assert json.loads(ws.recv(timeout=5))["type"] == "status"
    assert gateway.http.post("/api/estop").status_code == 200
    assert gateway.http.post("/api/reset").status_code == 200  # the operator token resets too


@ON_SQLITE
def test_tokens_the_api_does_not_know_get_nothing(stack: Stack, head_and_gateway: GatewayProcess) -> None:
    with client(head_and_gateway, "not-a-token") as stranger:
        response = stranger.put("/api/pose", json={"values": {"jaw_open": 5.0}})
        assert response.status_code == 401, response.text
        assert stranger.post("/api/estop").status_code == 401


def test_with_the_api_away_users_get_503_and_the_operator_still_stops_the_head(tmp_path: Path) -> None:
    head = SimulatedHeadThread(SimulatedHead(load_register_map()), port=free_port()).start()
    away = f"http://127.0.0.1:{free_port()}/api/users/me"
    gateway = GatewayProcess(head.port, tmp_path / "audit.jsonl", extra_env={"GATEWAY_USERS_URL": away})
    try:
        gateway.start().wait_connected()
        with client(gateway, "some-users-token") as user:
            response = user.post("/api/estop")
        assert response.status_code == 503 and response.json()["code"] == "users_unavailable", response.text
        assert gateway.http.post("/api/estop").status_code == 200
    finally:
        gateway.kill()
        head.stop()
