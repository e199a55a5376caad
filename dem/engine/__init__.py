"""The DEM engine: neighbour lists, force kernel, integrator, simulation loop.

Threading: Numba's OpenMP layer is preferred.  A time step opens two parallel
regions, and on the 2-core reference machine an (empty) region costs about
1.5 us with OpenMP against about 70 us with TBB and 150 us with the workqueue
layer, which at 10,000 particles is the difference between 1.45x and 2.0x on
two threads.  ``NUMBA_THREADING_LAYER`` (or ``NUMBA_THREADING_LAYER_PRIORITY``)
in the environment still decides when set.
"""
import os

import numba

if (numba.config.THREADING_LAYER == "default" and "NUMBA_THREADING_LAYER_PRIORITY" not in os.environ):
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]
