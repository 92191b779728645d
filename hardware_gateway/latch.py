"""The e-stop latch kept on disk, so that a restarted gateway starts latched.

In memory only, a gateway restarted after an e-stop (a crash, a deploy, the host rebooted) forgot it
and accepted poses again, although nobody had reset it; the head holds its own e-stop only until it
is power-cycled, and an e-stop sent while the link was down never reached it. The file is written
(atomically, fsynced) when the latch is set and removed by the reset that clears it.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path


class PersistedLatch:
    """One small JSON file: present means latched. `path` None keeps the latch in memory only."""

    def __init__(self, path: Path | None) -> None:
        self.path = path

    def load(self) -> str | None:
        """The source that set a latch still on disk (or None): a latch that cannot be read counts."""
        if self.path is None or not self.path.exists():
            return None
        try:
            record = json.loads(self.path.read_text())
            when = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(float(record["time_s"])))
            return f"{record['source']} at {when}, before a restart"
        except (OSError, ValueError, KeyError, TypeError):
            return "an unreadable latch file, before a restart"

    def set(self, source: str) -> None:
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        partial = self.path.with_name(self.path.name + ".partial")
        with partial.open("w") as handle:
            json.dump({"source": source, "time_s": time.time()}, handle)
            handle.flush()
            os.fsync(handle.fileno())
        partial.replace(self.path)

    def clear(self) -> None:
        if self.path is not None:
            self.path.unlink(missing_ok=True)
