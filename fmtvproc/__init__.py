"""fmtvproc: proving-ground campaign processing for heavy trucks.

CAN logs, data-logger channels and weather in; road load, engine fuel map and shift schedule out; a vehicle
simulation correlated to the measurements. See README.md and docs/contract.md for the outside contract.
"""

import os
from importlib.metadata import PackageNotFoundError, version

# One BLAS thread, set before numpy loads: a multi-threaded BLAS sums in an order that depends on the number of
# threads, so a regression's last digits would differ between a laptop, a CI runner and a dask worker (dask sets
# one thread), and the artifacts must be the same bytes everywhere (docs/contract.md §1). The matrices here are small;
# independent runs are parallel at a higher level (fmtvproc variants --workers, make -j, fmtvproc batch).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

try:
    __version__ = version("fmtvproc")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"
