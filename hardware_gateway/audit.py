"""Audit trail of every command the gateway receives, accepted or refused.

One JSON object per line (append-only, flushed per record) so that what was asked of the head, by
whom, and what was actually commanded after clamping can be reconstructed after the fact; the most
recent records are also kept in memory for `GET /api/audit`.
"""

from __future__ import annotations

import json
import math
import time
from collections import deque
from pathlib import Path
from typing import Any


def jsonable(value: Any) -> Any:
    """`value` with non-finite floats spelled as strings, so every line stays strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return repr(value)


class AuditLog:
    """Appends command records to a JSON-lines file (None: memory only) and keeps the latest ones."""

    def __init__(self, path: Path | None, keep: int = 1000) -> None:
        self.path = path
        self.recent: deque[dict[str, Any]] = deque(maxlen=keep)
        self._file = None
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._file = path.open("a", encoding="utf-8")

    def record(self, command: str, source: str, accepted: bool, **fields: Any) -> dict[str, Any]:
        entry = {"time_s": time.time(), "command": command, "source": source, "accepted": accepted, **fields}
        try:
            line = json.dumps(entry, allow_nan=False)
        except (ValueError, TypeError):  # a refused NaN, say: spell it out (rare, so not on every call)
            entry = jsonable(entry)
            line = json.dumps(entry, allow_nan=False)
        self.recent.append(entry)
        if self._file is not None:
            self._file.write(line + "\n")
            self._file.flush()
        return entry

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
