"""The facecloning engine: a pure numerical library (numpy, scipy, numba, meshing, file I/O).

It turns scans, head descriptions and material measurements into simulated and optimized skins.
It imports nothing from FastAPI, Celery, SQLAlchemy or Redis, so it is equally usable from the CLI,
from a notebook and from the workers. Sub-packages are organised by concept (`fem`, `materials`,
`head`, `design`, `geometry`, `fabrication`, `evaluate`).
"""

from .threads import configure_thread_pools

configure_thread_pools()  # before any numba kernel, PARDISO call or OpenBLAS load (threads.py)
