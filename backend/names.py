"""The names that become file and folder names on the servers: step keys and artifact names.

A step key names the step's scratch and checkpoint folders and the first part of its artifacts'
names; an artifact name becomes a path inside the bundle export. Both are refused (never rewritten)
unless they are plain relative names that stay where they are put: no `.` or `..` part, no leading
dot, no separators other than `/` between the parts of an artifact name. `inside` is the last line:
every folder a worker removes or writes is checked to resolve inside its own root.
"""

from __future__ import annotations

import re
from pathlib import Path

# A key: a leading letter, digit or '_' (so never '.', '..', a hidden name or one read as an option),
# then up to 99 more of those, '.' or '-'.
KEY_PATTERN = r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,99}$"
KEY_RULE = "1-100 letters, digits, '_', '-' or '.', the first a letter, digit or '_'"
_KEY = re.compile(KEY_PATTERN)
_PART = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9_.-]{0,199}$")


def is_key(key: str) -> bool:
    return isinstance(key, str) and bool(_KEY.match(key))


def is_relative_name(name: str) -> bool:
    """`a/b/c.vtu`: one or more `/`-separated parts, each a plain name (no '.', '..', '', '\\')."""
    return isinstance(name, str) and len(name) <= 1000 and all(_PART.match(p) for p in name.split("/"))


def inside(root: Path, *parts: str) -> Path:
    """`root / parts...`, refused with ValueError unless it resolves strictly inside `root`."""
    path = root.joinpath(*parts)
    resolved, base = path.resolve(), root.resolve()
    if resolved == base or not resolved.is_relative_to(base):
        raise ValueError(f"{'/'.join(parts)!r} would leave its folder")
    return path
