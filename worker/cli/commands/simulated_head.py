"""`facecloning simulated-head [--port 5020] [--register-map FILE]`: run the simulated head controller.

A Modbus TCP server with the register map's layout, first-order actuator dynamics, limits, a
heartbeat watchdog and e-stop behaviour (see hardware_gateway/simulated_head.py), for the demo and
for testing the gateway without the real head.
"""

from __future__ import annotations

import argparse

from worker.engine.errors import InputError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "simulated-head", help="run a simulated animatronic head (Modbus TCP server)"
    )
    parser.add_argument("--port", type=int, default=5020, help="Modbus TCP port (default 5020)")
    parser.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    parser.add_argument(
        "--register-map", default=None, metavar="FILE", help="register map TOML (default: demo head)"
    )
    parser.add_argument(
        "--time-constant-s",
        type=float,
        default=0.05,
        help="first-order actuator time constant (default 0.05 s)",
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import asyncio
    import logging

    from hardware_gateway.errors import ConfigError
    from hardware_gateway.register_map import load_register_map
    from hardware_gateway.simulated_head import SimulatedHead

    if not 0 < args.port < 65536:
        raise InputError(f"--port {args.port} is outside 1..65535")
    if not args.time_constant_s > 0:
        raise InputError("--time-constant-s must be positive")
    # pymodbus logs a client that goes away as an error with a frame dump; for a controller that is
    # normal life (the gateway restarting), and the watchdog is what reacts to it.
    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)
    try:
        register_map = load_register_map(args.register_map)
    except ConfigError as error:  # the gateway's bad register map, reported as any bad input is
        raise InputError(str(error)) from error
    head = SimulatedHead(register_map, time_constant_s=args.time_constant_s)
    print(
        f"facecloning simulated-head: Modbus TCP {args.host}:{args.port}, "
        f"{len(register_map.actuators)} actuators, watchdog {register_map.watchdog_timeout_s} s",
        flush=True,
    )
    try:
        asyncio.run(head.serve(args.host, args.port))
    except OSError as error:
        raise InputError(str(error)) from error
    return 0
