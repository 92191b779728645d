"""API tokens: a user lists and revokes their own, tokens expire, an admin disables a user (every token
revoked, from the API and the CLI), and a token passed in the query string stays out of access logs.
Against the real service on SQLite and PostgreSQL."""

from __future__ import annotations

import logging
from datetime import timedelta

import httpx

from tests.service.stack import Stack


def _age_token(stack: Stack, token_id: int, days: float) -> None:
    """Backdate one token's creation, as if it had been issued `days` ago."""
    from sqlalchemy import update

    from backend.core.config import Settings
    from backend.db import session_factory
    from backend.models import ApiToken, utcnow

    settings = Settings(database_url=stack.env["DATABASE_URL"], data_dir=stack.data_dir)
    with session_factory(settings)() as session:
        session.execute(
            update(ApiToken).where(ApiToken.id == token_id).values(created_at=utcnow() - timedelta(days=days))
        )
        session.commit()


def test_a_user_lists_and_revokes_their_tokens(stack: Stack) -> None:
    first = stack.new_user()
    with stack.client(first) as client:
        second = client.post("/api/users/me/tokens").json()
        listed = client.get("/api/users/me/tokens").json()
        assert {row["id"] for row in listed} >= {second["id"]} and len(listed) == 2
        assert all("token" not in row and row["expires_at"] for row in listed)
        assert client.delete(f"/api/users/me/tokens/{second['id']}").status_code == 204
    with stack.client(second["token"]) as revoked:
        response = revoked.get("/api/users/me")
    assert response.status_code == 401 and "revoked" in response.json()["detail"]
    with stack.client(first) as client:
        assert client.get("/api/users/me").status_code == 200  # the other token still works
        assert client.delete("/api/users/me/tokens/999999").status_code == 404


def test_nobody_revokes_another_users_token(stack: Stack) -> None:
    victim = stack.new_user()
    with stack.client(victim) as client:
        victim_token_id = client.get("/api/users/me/tokens").json()[0]["id"]
    with stack.client(stack.new_user()) as other:
        assert other.delete(f"/api/users/me/tokens/{victim_token_id}").status_code == 404
    with stack.client(victim) as client:
        assert client.get("/api/users/me").status_code == 200


def test_an_old_token_has_expired(stack: Stack) -> None:
    token = stack.new_user()
    with stack.client(token) as client:
        token_id = client.get("/api/users/me/tokens").json()[0]["id"]
    _age_token(stack, token_id, days=91)  # the default lifetime is 90 days
    with stack.client(token) as client:
        response = client.get("/api/users/me")
    assert response.status_code == 401 and "expired" in response.json()["detail"]


def test_an_admin_disables_a_user_from_the_api_and_the_cli(stack: Stack) -> None:
    name = "disable-me-api"
    with stack.client(stack.admin_token) as admin:
        created = admin.post("/api/users", json={"name": name}).json()
        with stack.client(created["token"]) as client:
            assert client.post("/api/users/me/tokens").status_code == 201
        assert admin.post(f"/api/users/{created['id']}/revoke-tokens").json() == {"revoked": 2}
    with stack.client(created["token"]) as client:
        assert client.get("/api/users/me").status_code == 401
    with stack.client(stack.new_user()) as not_admin:
        assert not_admin.post(f"/api/users/{created['id']}/revoke-tokens").status_code == 403

    with stack.client(stack.admin_token) as admin:
        again = admin.post("/api/users", json={"name": "disable-me-cli"}).json()
    result = stack.run_cli("admin", "revoke-tokens", "disable-me-cli")
    assert result.returncode == 0 and "revoked 1 token" in result.stdout, result.stderr
    with stack.client(again["token"]) as client:
        assert client.get("/api/users/me").status_code == 401
    unknown = stack.run_cli("admin", "revoke-tokens", "nobody-by-this-name")
    assert unknown.returncode == 2 and len(unknown.stderr.strip().splitlines()) == 1


def test_a_query_string_token_is_kept_out_of_the_access_log() -> None:
    from backend.main import RedactTokens

    record = logging.LogRecord(
        "uvicorn.access",
        logging.INFO,
        __file__,
        0,
        '%s - "%s %s HTTP/%s" %d',
        ("127.0.0.1:5", "GET", "/api/jobs/1/events?access_token=fc_secret&x=1", "1.1", 200),
        None,
    )
    assert RedactTokens().filter(record)
    assert "fc_secret" not in record.getMessage() and "access_token=***" in record.getMessage()
    assert "x=1" in record.getMessage()


def test_the_stream_still_takes_a_query_token(stack: Stack) -> None:
    token = stack.new_user()
    response = httpx.get(f"{stack.url}/api/jobs/999999/events", params={"access_token": token}, timeout=10)
    assert response.status_code == 404  # authenticated, and no such job
