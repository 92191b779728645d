"""How the engine names files in the JSON it writes and the summaries it returns.

What an engine command writes must stay meaningful when its output folder is moved, downloaded or
stored elsewhere (the service keeps it as a job's artifacts, far from the worker's scratch folder):
a file inside the output folder is named relative to it, and an input (a bundle, a mesh, a CSV,
wherever the caller keeps it) by its name alone, never by a path on this machine. Its error messages
name files the same way: the service shows them to the job's user, for whom the worker's scratch
folder means nothing.
"""

from __future__ import annotations

import os
from pathlib import Path


def recorded_path(path: str | Path, out_dir: str | Path | None = None) -> str:
    """`path` as the engine's JSON names it: relative to `out_dir` (with "/") when it lies inside it,
    else its file or folder name."""
    # abspath, not resolve: a symlinked input keeps the name the caller gave it
    absolute = Path(os.path.abspath(path))
    if out_dir is not None:
        try:
            return absolute.relative_to(os.path.abspath(out_dir)).as_posix()
        except ValueError:
            pass
    return absolute.name


def error_reason(error: BaseException, path: str | Path) -> str:
    """A library's complaint about the file at `path`, fit for an engine message: an OSError by its
    reason alone, any other with `path` (as given, absolute or resolved) cut to its name."""
    # An OSError's text and meshio's repeat the path they were given: on a worker, a scratch folder,
    # which the message would otherwise show the job's user.
    if isinstance(error, OSError) and error.strerror:
        return error.strerror
    text, name = str(error), recorded_path(path)
    # longest first: a relative path given is the tail of its absolute form, which must go whole
    for form in sorted({str(path), os.path.abspath(path), str(Path(path).resolve())}, key=len, reverse=True):
        text = text.replace(form, name)
    return text
