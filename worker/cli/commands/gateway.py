"""`facecloning gateway --head HOST:PORT [--port 8100] [--register-map FILE]`: run the hardware gateway.

Serves the gateway's HTTP + WebSocket API (bound to loopback unless --host says otherwise) and relays
poses to the head controller at HOST:PORT over Modbus TCP. Settings come from GATEWAY_* environment
variables (GATEWAY_TOKEN is required outside GATEWAY_MODE=development/demo); flags override them.
"""

from __future__ import annotations

import argparse

from worker.engine.errors import InputError


def parse_host_port(text: str) -> tuple[str, int]:
    """'HOST:PORT' -> (host, port); raises InputError naming the problem."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise InputError(f"--head must be HOST:PORT (e.g. 127.0.0.1:5020), got '{text}'")
    return host.strip("[]"), int(port)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "gateway", help="run the hardware gateway (HTTP/WebSocket -> Modbus TCP head controller)"
    )
    parser.add_argument(
        "--head", required=True, metavar="HOST:PORT", help="the head controller's Modbus TCP address"
    )
    parser.add_argument("--port", type=int, default=None, help="HTTP port (default 8100, env GATEWAY_PORT)")
    parser.add_argument(
        "--host", default=None, help="HTTP bind address (default 127.0.0.1, env GATEWAY_HOST)"
    )
    parser.add_argument(
        "--register-map", default=None, metavar="FILE", help="register map TOML (default: demo head)"
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import faulthandler
    import logging
    import signal

    import uvicorn

    from hardware_gateway.app import create_app
    from hardware_gateway.config import DEVELOPMENT_TOKEN, GatewaySettings
    from hardware_gateway.errors import ConfigError

    head_host, head_port = parse_host_port(args.head)
    overrides = {"head_host": head_host, "head_port": head_port}
    for key in ("port", "host", "register_map"):
        if getattr(args, key) is not None:
            overrides[key] = getattr(args, key)
    settings = GatewaySettings(**overrides)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    # The gateway reports link trouble itself (status, audit, log); pymodbus' own error lines with
    # frame dumps would only repeat it.
    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)
    faulthandler.register(signal.SIGUSR1)  # `kill -USR1 <pid>` prints every thread's stack
    try:
        app = create_app(settings)
        token = settings.effective_token()
    except ConfigError as error:  # the gateway's bad settings, reported as any bad input is
        raise InputError(str(error)) from error
    if token == DEVELOPMENT_TOKEN:  # development/demo mode without GATEWAY_TOKEN
        print(
            f"facecloning gateway: {settings.mode} mode, token {DEVELOPMENT_TOKEN} (loopback only)",
            flush=True,
        )
    print(
        f"facecloning gateway: http://{settings.host}:{settings.port} -> head {head_host}:{head_port}",
        flush=True,
    )
    uvicorn.run(app, host=settings.host, port=settings.port, log_level="warning", access_log=False)
    return 0
