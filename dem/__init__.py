"""Dibble's DEM core.

OpenMP threads (Numba's preferred layer here, see :mod:`dem.engine`) that wait at the end of a
parallel region spin before they sleep.  GNU OpenMP's default spin (300,000 iterations) makes a
two-thread run collapse when the cores are shared with other work: on the 2-core reference
machine, beside a two-worker calibration campaign, the 10k-bed benchmark on 2 threads ran at
0.31 M particle-steps/s with the default against 3.36 M with 1,000 spins, and on an idle machine
both gave the same (5.3-6.5 M).  The default is set here, before any OpenMP runtime starts;
``GOMP_SPINCOUNT`` (or ``OMP_WAIT_POLICY``) in the environment still decides when set.
"""
import os

if "GOMP_SPINCOUNT" not in os.environ and "OMP_WAIT_POLICY" not in os.environ:
    os.environ["GOMP_SPINCOUNT"] = "1000"
