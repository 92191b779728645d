"""Keep the numerical libraries' thread pools from spinning against each other.

One engine process runs three thread pools on the same cores: numba's parallel kernels (OpenMP,
libgomp), MKL PARDISO (Intel OpenMP, libiomp5) and the OpenBLAS that numpy and scipy each bundle. After
a parallel region each keeps its threads busy-waiting for more work (libiomp5 for 200 ms by default,
libgomp and OpenBLAS likewise), so when the FEM alternates between assembly (numba), factorization
(MKL) and vector algebra (OpenBLAS) every library finds the cores held by the others' spinning threads.
Measured on the 60k-tet slab of `benchmarks/bench_fem.py` (2 cores): 7.9 s with the libraries'
defaults, 3.3 s with KMP_BLOCKTIME=0, 2.5 s with OpenBLAS on one thread as well, 2.0 s with
OMP_WAIT_POLICY=PASSIVE too; a factorization then takes 0.17 s instead of 0.45 s.

So threads sleep as soon as their region ends, and OpenBLAS (here only dot products and norms of
vectors, far below the size where threads pay) runs on one thread. Values a user has set in the
environment win. The environment is read when each library initializes its pool: the engine sets it
on import, before the first numba kernel or PARDISO call; OpenBLAS may already be loaded (numpy imported
first, e.g. in a notebook), so its limit is also applied at run time through threadpoolctl.
"""

from __future__ import annotations

import os
import sys

from threadpoolctl import ThreadpoolController

ENVIRONMENT = {
    "KMP_BLOCKTIME": "0",  # Intel OpenMP (MKL PARDISO): sleep right after a parallel region
    "OMP_WAIT_POLICY": "PASSIVE",  # every OpenMP runtime, numba's libgomp included
    "OPENBLAS_NUM_THREADS": "1",  # OpenBLAS libraries loaded from now on
}


def configure_thread_pools() -> None:
    """Set the defaults above (keeping the user's own values) and limit OpenBLAS libraries that are
    already loaded to the thread count OPENBLAS_NUM_THREADS asks for."""
    for name, value in ENVIRONMENT.items():
        os.environ.setdefault(name, value)
    if "numpy" not in sys.modules:
        return  # OpenBLAS is not loaded yet; it will read the environment

    threads = int(os.environ["OPENBLAS_NUM_THREADS"])
    ThreadpoolController().select(internal_api="openblas").limit(limits=threads)
