"""Child-process entry that runs pytetwild on one shell (see `tetmesh.tetrahedralize_shell`).

fTetWild writes `__tracked_surface.stl` into the current directory and holds the GIL for minutes, so the
engine runs it in a child process whose working directory is a private temporary folder: the parent stays
responsive to cancellation and nothing is written next to the user's files.
Usage: python -m worker.engine.geometry._tetwild_job IN.npz OUT.npz
"""

from __future__ import annotations

import sys

import numpy as np


def main(in_path: str, out_path: str) -> None:
    import pytetwild

    data = np.load(in_path)
    points, tets = pytetwild.tetrahedralize(
        data["vertices"], data["faces"].astype(np.int32),
        edge_length_abs=float(data["edge_mm"]), epsilon=float(data["epsilon_rel"]),
        num_opt_iter=int(data["num_opt_iter"]), stop_energy=float(data["stop_energy"]),
        num_threads=int(data["num_threads"]),
        # fTetWild's native ordering gives negatively oriented tets; VTK ordering gives positive volume.
        vtk_ordering=True, quiet=True,
    )
    np.savez(out_path, points=np.asarray(points, dtype=np.float64), tets=np.asarray(tets, dtype=np.int64))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
