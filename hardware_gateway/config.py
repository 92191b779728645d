"""The gateway's settings: one pydantic-settings class, read from GATEWAY_* environment variables.

The token shared with the backend (`GATEWAY_TOKEN`) is required: without it the gateway refuses to
start unless `GATEWAY_MODE` is explicitly `development` or `demo`, where it falls back to a
well-known development token and then only on a loopback address. Nothing else in the gateway reads
the environment; the CLI passes its flags as overrides.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Literal

from pydantic import SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

from hardware_gateway.errors import ConfigError

DEVELOPMENT_TOKEN = "facecloning-development-gateway-token"
REPO_ROOT = Path(__file__).resolve().parents[1]


class GatewaySettings(BaseSettings):
    """Every knob of the gateway; times in seconds."""

    model_config = SettingsConfigDict(env_prefix="GATEWAY_", extra="ignore")

    mode: Literal["production", "development", "demo"] = "production"
    token: SecretStr | None = None
    host: str = "127.0.0.1"  # HTTP bind address: loopback unless deliberately exposed
    port: int = 8100
    head_host: str = "127.0.0.1"
    head_port: int = 5020
    register_map: Path | None = None  # None: the demo head's default map
    control_period_s: float = 0.01
    poll_period_s: float = 0.05
    stale_after_s: float = 0.25
    request_timeout_s: float = 0.5
    reconnect_min_s: float = 0.1
    reconnect_max_s: float = 2.0
    # The facecloning API's `GET /api/users/me`: with it, users call the gateway with their own API
    # tokens (hardware_gateway/users.py), remembered for `user_cache_s`; without it only GATEWAY_TOKEN.
    users_url: str | None = None
    user_cache_s: float = 30.0
    audit_log: Path | None = REPO_ROOT / "var" / "gateway" / "audit.jsonl"
    # The e-stop latch on disk (hardware_gateway/latch.py): a restarted gateway starts latched.
    estop_latch: Path | None = REPO_ROOT / "var" / "gateway" / "estop.json"
    # Bounds on one request (hardware_gateway/limits.py): 4 MB holds about 26,000 frames of the demo
    # head's 18 actuators.
    max_body_bytes: int = 4_000_000
    max_sequence_frames: int = 36_000
    max_sequence_duration_s: float = 600.0
    max_sequence_start_ahead_s: float = 10.0
    # Browser origins allowed to call the gateway, comma-separated (the UI is served by the backend,
    # another origin than the gateway's).
    cors_origins: str = (
        "http://127.0.0.1:8000,http://localhost:8000,http://127.0.0.1:8080,http://localhost:8080,"
        "http://127.0.0.1:5173,http://localhost:5173"
    )

    def cors_origin_list(self) -> list[str]:
        return [origin.strip() for origin in self.cors_origins.split(",") if origin.strip()]

    def effective_token(self) -> str:
        """The bearer token requests must carry; raises ConfigError when it may not be defaulted."""
        if self.token is not None and self.token.get_secret_value():
            return self.token.get_secret_value()
        if self.mode == "production":
            raise ConfigError(
                "GATEWAY_TOKEN is not set; set it to the token shared with the backend "
                "(or GATEWAY_MODE=development for a local demo)"
            )
        if not _is_loopback(self.host):
            raise ConfigError(
                f"refusing the development token on non-loopback address {self.host}; set GATEWAY_TOKEN"
            )
        return DEVELOPMENT_TOKEN


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
