"""Child-process entry that runs pytetwild on one shell (see `tetmesh.tetrahedralize_shell`).

fTetWild writes `__tracked_surface.stl` into the current directory and holds the GIL for minutes, so the
engine runs it in a child process whose working directory is a private temporary folder: the parent stays
responsive to cancellation and nothing is written next to the user's files. The child asks the kernel
to kill it when its parent dies (no thread of its own could notice while fTetWild holds the GIL), so a
killed CLI or worker leaves no fTetWild behind. It also records whether the seeded std::random_device
(`_seeded_random`, preloaded by the parent) is the one fTetWild calls: then the mesh is reproducible.
Usage: python -m worker.engine.geometry._tetwild_job IN.npz OUT.npz [PARENT_PID]
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

import numpy as np
import pytetwild

PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int) -> None:
    """SIGKILL this process when the parent goes (Linux prctl); exit now if it is already gone."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):  # not Linux: the parent's kill on cancel still applies
        return
    if os.getppid() != parent_pid:  # it died before the request took effect
        os._exit(1)


GETVAL = "_ZNSt13random_device9_M_getvalEv"  # std::random_device::_M_getval(), the one draw fTetWild makes


def random_device_is_seeded() -> bool:
    """True when the process-wide std::random_device draw resolves to the preloaded seeded library."""
    preloaded = [
        path
        for path in os.environ.get("LD_PRELOAD", "").split(os.pathsep)
        if path.endswith(".so") and "_seeded_random" in os.path.basename(path)
    ]
    if not preloaded:
        return False
    try:
        seeded = ctypes.cast(getattr(ctypes.CDLL(preloaded[0]), GETVAL), ctypes.c_void_p).value
        # The global lookup finds the first definition in load order (pytetwild has loaded libstdc++).
        active = ctypes.cast(getattr(ctypes.CDLL(None), GETVAL), ctypes.c_void_p).value
    except (OSError, AttributeError):
        return False
    return seeded is not None and seeded == active


def main(in_path: str, out_path: str) -> None:
    data = np.load(in_path)
    points, tets = pytetwild.tetrahedralize(
        data["vertices"],
        data["faces"].astype(np.int32),
        edge_length_abs=float(data["edge_mm"]),
        epsilon=float(data["epsilon_rel"]),
        num_opt_iter=int(data["num_opt_iter"]),
        stop_energy=float(data["stop_energy"]),
        num_threads=int(data["num_threads"]),
        # fTetWild's native ordering gives negatively oriented tets; VTK ordering gives positive volume.
        vtk_ordering=True,
        quiet=True,
    )
    np.savez(
        out_path,
        points=np.asarray(points, dtype=np.float64),
        tets=np.asarray(tets, dtype=np.int64),
        seeded=random_device_is_seeded(),
    )


if __name__ == "__main__":
    if len(sys.argv) > 3:
        die_with_parent(int(sys.argv[3]))
    main(sys.argv[1], sys.argv[2])
