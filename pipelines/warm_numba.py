"""Compile the numba kernels into numba's on-disk cache at install time (`make setup`), so that the first
`make all` after it is not 10-30 s slower than the next ones (issue 24).

It calls each compiled function once with the argument types the pipeline gives it: the two solvers over FTP-72
with the baseline model (automatic) and an AMT model, a kinematic run fuelled again, the fuel meter's lag, the
gap's Newey-West sums, the coast-down check's integrator.
The cache is keyed on the argument types; a type that differs here from the pipeline's would
only mean that one compiles on first use as before (checked once by running make all on an empty cache after
this: no new cache entry)."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np


def main() -> None:
    start = time.perf_counter()
    from fmtvproc.coastdown.check import _rk4_coast
    from fmtvproc.config import load_cycle
    from fmtvproc.hac import long_run_sum
    from fmtvproc.lag import first_order_lag
    from fmtvproc.sim.model import load_sim_model
    from fmtvproc.sim.simulate import kinematic_run, refuelled_columns, simulate_cycle

    cycle = load_cycle("ftp72")
    for model in ("fmtv_allison_baseline", "fmtv_zf_base_fd"):
        params = load_sim_model(model).params()
        # a config's fuel map is read-only, a fitted or drawn one (bsfc, variants' draws) writable: two types
        for p in (params, replace(params, fuel_kgph=np.array(params.fuel_kgph))):
            for method in ("dynamic", "kinematic"):
                simulate_cycle(p, cycle, method=method)
            kept = kinematic_run(p, cycle)
            refuelled_columns(kept, replace(p, overrun_fuel_cutoff=False), kept.driver, kept.dt_s)
    first_order_lag(np.ones(3), 0.1, 1.0)
    long_run_sum(np.ones((3, 2)), np.zeros(3, dtype=np.int64), 2)
    t = np.linspace(0.0, 1.0, 3)
    _rk4_coast(t, t, t, t, t, t, 20.0, 500.0, 1.0, 0.03, 0.0, np.zeros(5), 1.0, 1.2, 7.0, 9000.0, 9100.0)
    print(f"numba kernels compiled and cached in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
