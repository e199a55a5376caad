"""Why the force pass costs more per particle-step on a bigger bed: cache residency, measured.

    python scripts/cache_residency.py [STATE] [TILE] [REPEATS]

Builds the anchor 'settle' problem (dem.bench) on STATE (tiled TILE x TILE, as
``dibble bench --tile``), runs 200 steps (the anchor beds are settled; this compiles), then times the force kernel on
the frozen state, one thread, in two ways, alternated over five rounds:

* warm: the kernel called REPEATS times in a row (a state that fits the caches stays there);
* cold: before each call a 256 MB buffer is written and read, which evicts the caches (32 MB L3
  on this host), so every array the pass touches comes from memory; only the call is timed.

It prints one JSON line: ns per particle-step warm and cold (min and median of the rounds), the
bytes the pass must move per particle (the arrays it reads or writes: particle data, list,
history, force buffers), and the host's one-core memory bandwidth measured by a read loop and a
copy loop over 512 MB (so the bytes cost at least bytes / bandwidth per particle-step when
nothing of the state is cached).
"""
import json
import sys
import time

import numba
import numpy as np

import dem.bench as B


@numba.njit(cache=True, fastmath=True)
def _read(a):
    s = 0.0
    for i in range(a.size):
        s += a[i]
    return s


@numba.njit(cache=True)
def _copy(a, b):
    for i in range(a.size):
        b[i] = a[i]


@numba.njit(cache=True)
def _evict(buf):
    for i in range(0, buf.size, 8):     # one write per 64-byte line
        buf[i] += 1.0
    return _read(buf)


def bandwidth_gb_s(n_bytes=512 * 2 ** 20, rounds=5):
    """(read, copy) bandwidth of one core in GB/s over arrays of ``n_bytes`` (copy: bytes read +
    written, the write-allocate read not counted), best of ``rounds``."""
    a = np.ones(n_bytes // 8)
    b = np.zeros_like(a)
    _read(a[:1000]), _copy(a[:1000], b[:1000])
    r, c = [], []
    for _ in range(rounds):
        t = time.perf_counter()
        _read(a)
        r.append(n_bytes / (time.perf_counter() - t) / 1e9)
        t = time.perf_counter()
        _copy(a, b)
        c.append(2 * n_bytes / (time.perf_counter() - t) / 1e9)
    return max(r), max(c)


def main(state_path="../shared/anchors/bed100ms_10000.txt", tile=1, repeats=20):
    sim = B.settle_simulation(B.load_state(state_path, tile), threads=1)
    sim.run(steps=200)
    once, arrays = B.frozen_force_pass(sim)
    nl_nbr, hist = arrays["nl_nbr"], arrays["hist"]
    bytes_per_particle = sum(x.nbytes for x in arrays.values()) / sim.n

    buf = np.zeros(256 * 2 ** 20 // 8)
    once()
    _evict(buf)
    warm, cold = [], []
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(repeats):
            once()
        warm.append((time.perf_counter() - t) / repeats / sim.n * 1e9)
        total = 0.0
        for _ in range(repeats):
            _evict(buf)
            t = time.perf_counter()
            once()
            total += time.perf_counter() - t
        cold.append(total / repeats / sim.n * 1e9)
    read_bw, copy_bw = bandwidth_gb_s()
    print(json.dumps({
        "state": state_path, "tile": tile, "particles": sim.n,
        "list_entries_per_particle": round(nl_nbr.size / sim.n, 2),
        "history_columns": int(hist.shape[1]),
        "warm_ns": {"min": round(min(warm), 1), "median": round(float(np.median(warm)), 1)},
        "cold_ns": {"min": round(min(cold), 1), "median": round(float(np.median(cold)), 1)},
        "bytes_per_particle": round(bytes_per_particle, 1),
        "read_bandwidth_GB_s": round(read_bw, 2), "copy_bandwidth_GB_s": round(copy_bw, 2),
        "streaming_floor_ns": round(bytes_per_particle / read_bw, 1),
    }))


if __name__ == "__main__":
    a = sys.argv[1:]
    main(a[0] if a else "../shared/anchors/bed100ms_10000.txt", int(a[1]) if len(a) > 1 else 1,
         int(a[2]) if len(a) > 2 else 20)
