"""Entry point of the `facecloning` console script.

Sub-commands live one per module in `worker.cli.commands`; each module defines
`register(subparsers)` which adds its parser and sets `run=<function(args) -> int>`. Modules import
their heavy dependencies (numba, FastAPI, pymodbus) inside `run`, so `facecloning --help` stays fast.

Exit codes: 0 success, 1 the computation ran but did not succeed (e.g. Newton did not converge),
2 bad input (one line on stderr naming the problem, never a traceback).
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from worker.cli import commands
from worker.engine.errors import Cancelled, InputError, NotConverged

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


class OneLineArgumentParser(argparse.ArgumentParser):
    """argparse prints the whole usage on error; we print one line and exit 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_BAD_INPUT)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineArgumentParser(
        prog="facecloning",
        description="Physical face cloning: skin simulation, design and fabrication for animatronic heads.",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, parser_class=OneLineArgumentParser)
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        module.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args) or EXIT_OK)
    except InputError as error:
        sys.stderr.write(f"facecloning {args.command}: error: {error}\n")
        return EXIT_BAD_INPUT
    except (Cancelled, NotConverged) as error:
        sys.stderr.write(f"facecloning {args.command}: {error}\n")
        return EXIT_FAILED
    except KeyboardInterrupt:
        sys.stderr.write(f"facecloning {args.command}: interrupted\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
