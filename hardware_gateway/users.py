"""Who is calling the gateway: the holder of the gateway's own token (the operator), or a facecloning
user, identified by their own API token, which the gateway asks the facecloning API about.

So a browser needs no shared secret: it calls the gateway with the token its user already holds, the
audit trail names that user, and only the operator and admins may reset an e-stop (anyone may press
one). A user's answer is remembered for `cache_s`, so the pose stream costs one dictionary lookup per
command, and a revoked token stops working here within that time.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass

import httpx

MAX_REMEMBERED = 1000  # distinct tokens remembered at once; more clears the memory


@dataclass(frozen=True)
class Caller:
    """A request's sender: `name` for the audit trail; `may_reset` the e-stop."""

    name: str
    may_reset: bool


OPERATOR = Caller("operator", may_reset=True)


class UsersUnavailable(Exception):
    """The facecloning API did not answer whether a token is a user's."""


class UserDirectory:
    """Looks a bearer token up at `url` (the API's `GET /api/users/me`); None: no users (only the
    gateway's token works)."""

    def __init__(self, url: str | None, cache_s: float, timeout_s: float = 2.0) -> None:
        self.url = url
        self.cache_s = cache_s
        self.timeout_s = timeout_s
        self._known: dict[str, tuple[float, Caller]] = {}
        self._client: httpx.AsyncClient | None = None

    async def caller(self, token: str) -> Caller | None:
        """The user holding `token`, or None when it is no user's (unknown, revoked, expired)."""
        if self.url is None:
            return None
        key = hashlib.sha256(token.encode()).hexdigest()
        known = self._known.get(key)
        if known is not None and known[0] > time.monotonic():
            return known[1]
        if self._client is None:
            self._client = httpx.AsyncClient(timeout=self.timeout_s)
        try:
            response = await self._client.get(self.url, headers={"Authorization": f"Bearer {token}"})
        except httpx.HTTPError as error:
            raise UsersUnavailable(f"the facecloning API does not answer ({type(error).__name__})") from error
        if response.status_code == 401:
            self._known.pop(key, None)
            return None
        if response.status_code != 200:
            raise UsersUnavailable(f"the facecloning API answered {response.status_code}")
        user = response.json()
        caller = Caller(name=str(user["name"]), may_reset=bool(user.get("is_admin")))
        if len(self._known) >= MAX_REMEMBERED:
            self._known.clear()
        self._known[key] = (time.monotonic() + self.cache_s, caller)
        return caller

    async def close(self) -> None:
        if self._client is not None:
            await self._client.aclose()
            self._client = None
