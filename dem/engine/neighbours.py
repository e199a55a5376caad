"""Neighbour search: cell binning + half Verlet list with a skin.

The list holds, for every particle i, the particles j > i (not of the same
clump) with |x_i - x_j| < r_i + r_j + skin.  It stays valid until some particle
has moved more than skin/2 since the build.  Building costs O(N): a counting
sort of the particles into cubic cells of edge 2 r_max + skin (hashed into ~2 n
buckets when the bounding box holds too many cells), then, for each i, a scan of
the cells that overlap the box of half-width r_i + r_max + skin around it: up to 27
cells for the largest particles, as few as 8 for the small ones of a wide size
range (the lists are the same, in the same order, as with the full 27-cell
stencil; the build is 1.1-1.25x faster on the anchor beds and a cohesive pour).
Cells sized by the median radius instead (more, smaller cells) made the builds
1.2-2x slower: the cost is in visiting cells, not in the distance tests, so the
cells are visited once per build (neighbours go to scratch sized from the old list,
then into place), not once to count and once to write: 7.8 -> 3.9 ms and 10.2 -> 5.2
ms for the 8500 spheres of a standard pour (stream; pile), identical lists.
Contact history moves with the pair on a rebuild.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ..geometry.walls import PLANE, REVOLUTION
from .kernel import HIST, revolution_distance


MAX_CELLS_PER_AXIS = 1 << 20
LIST_BLOCK = 256                         # particles per block of the one-pass list build
HASH_MULTIPLIER = -7046029254386353131   # 0x9E3779B97F4A7C15 (Fibonacci hashing) as a signed int64


@njit(cache=True, inline="always")
def _cell_key(cx, cy, cz, dims):
    return (cz * dims[1] + cy) * dims[0] + cx


@njit(cache=True, inline="always")
def _bucket(key, n_buckets, hashed):
    """Bucket of a cell: the cell itself on a dense grid, a multiplicative hash otherwise."""
    if hashed:
        return ((key * HASH_MULTIPLIER) >> 17) & (n_buckets - 1)
    return key


@njit(cache=True)
def bin_particles(pos, cell_size, max_cells):
    """Counting sort into cubic cells of edge ``cell_size`` over the particles' bounding box.

    If the box holds more than ``max_cells`` cells (a tall, sparse domain such as a funnel
    above a table, or a particle that bounced far away), the cells are hashed into a
    power-of-two table of >= 2 n buckets instead of enlarged, so a cell never holds more
    particles than a cell of the requested size.  Returns (lo, dims, n_buckets, hashed,
    bucket_start, bucket_items, item_key); ``item_key`` is each listed particle's cell."""
    n = pos.shape[0]
    lo = np.empty(3)
    hi = np.empty(3)
    for c in range(3):
        lo[c] = 1e300
        hi[c] = -1e300
    for i in range(n):
        for c in range(3):
            v = pos[i, c]
            if v < lo[c]:
                lo[c] = v
            if v > hi[c]:
                hi[c] = v
    if n == 0:
        for c in range(3):
            lo[c] = 0.0
            hi[c] = 0.0
    dims = np.empty(3, dtype=np.int64)
    total = 1.0
    for c in range(3):
        dims[c] = min(max(1, int((hi[c] - lo[c]) / cell_size) + 1), MAX_CELLS_PER_AXIS)
        total *= dims[c]
    hashed = total > max_cells
    if hashed:
        n_buckets = 1
        while n_buckets < 2 * n:
            n_buckets *= 2
    else:
        n_buckets = int(total)
    key_of = np.empty(n, dtype=np.int64)
    counts = np.zeros(n_buckets + 1, dtype=np.int64)
    for i in range(n):
        cx = min(int((pos[i, 0] - lo[0]) / cell_size), dims[0] - 1)
        cy = min(int((pos[i, 1] - lo[1]) / cell_size), dims[1] - 1)
        cz = min(int((pos[i, 2] - lo[2]) / cell_size), dims[2] - 1)
        key_of[i] = _cell_key(cx, cy, cz, dims)
        counts[_bucket(key_of[i], n_buckets, hashed) + 1] += 1
    for c in range(n_buckets):
        counts[c + 1] += counts[c]
    fill = counts[:-1].copy()
    items = np.empty(n, dtype=np.int64)
    item_key = np.empty(n, dtype=np.int64)
    for i in range(n):
        b = _bucket(key_of[i], n_buckets, hashed)
        items[fill[b]] = i
        item_key[fill[b]] = key_of[i]
        fill[b] += 1
    return lo, dims, n_buckets, hashed, counts, items, item_key


@njit(cache=True, inline="always")
def _cell_range(x, reach, lo, cell_size, dim):
    """Cells [first, last] of one axis that hold coordinates within ``reach`` of x (binning
    clamps to [0, dim - 1], and so does this; the reach has a relative margin of 1e-9 so that
    rounding in the divisions never drops a cell)."""
    r = reach * (1.0 + 1e-9)
    first = int(max(x - r - lo, 0.0) / cell_size)
    last = int(max(x + r - lo, 0.0) / cell_size)
    return min(first, dim - 1), min(last, dim - 1)


@njit(cache=True)
def _scan(i, pos, radius, clump, skin, rmax, lo, cell_size, dims, n_buckets, hashed, cell_start, cell_items,
          item_key, out, base, limit):
    """Count the neighbours j > i of i, writing each to ``out[base + k]`` while that index is
    below ``limit`` (``limit = base`` only counts): every j within r_i + r_j + skin <= r_i +
    r_max + skin lies in the cells of :func:`_cell_range`."""
    reach = radius[i] + rmax + skin
    x0, x1 = _cell_range(pos[i, 0], reach, lo[0], cell_size, dims[0])
    y0, y1 = _cell_range(pos[i, 1], reach, lo[1], cell_size, dims[1])
    z0, z1 = _cell_range(pos[i, 2], reach, lo[2], cell_size, dims[2])
    count = 0
    for z in range(z0, z1 + 1):
        for y in range(y0, y1 + 1):
            for x in range(x0, x1 + 1):
                key = _cell_key(x, y, z, dims)
                c = _bucket(key, n_buckets, hashed)
                for s in range(cell_start[c], cell_start[c + 1]):
                    if hashed and item_key[s] != key:   # another cell in the same bucket
                        continue
                    j = cell_items[s]
                    if j <= i:
                        continue
                    if clump[i] >= 0 and clump[i] == clump[j]:
                        continue
                    dx = pos[i, 0] - pos[j, 0]
                    dy = pos[i, 1] - pos[j, 1]
                    dz = pos[i, 2] - pos[j, 2]
                    cut = radius[i] + radius[j] + skin
                    if dx * dx + dy * dy + dz * dz < cut * cut:
                        if base + count < limit:
                            out[base + count] = j
                        count += 1
    return count


@njit(cache=True)
def _block_capacity(n, block, old_start, old_nbr, old_index):
    """Offsets of each block's scratch in a one-pass build: room for its particles' old list
    lengths (the mean for particles new to the list) x 1.25, plus 2 per particle and 16."""
    nblk = (n + block - 1) // block
    n_old = old_start.shape[0] - 1
    mean_old = old_nbr.shape[0] / max(n_old, 1)
    cap = np.zeros(nblk + 1, dtype=np.int64)
    for b in range(nblk):
        i0, i1 = b * block, min(n, (b + 1) * block)
        expected = 0.0
        for i in range(i0, i1):
            oi = old_index[i]
            expected += old_start[oi + 1] - old_start[oi] if oi >= 0 else mean_old
        cap[b + 1] = cap[b] + int(1.25 * expected) + 2 * (i1 - i0) + 16
    return cap


@njit(parallel=True, cache=True)
def build_pair_list(pos, radius, clump, skin, old_start, old_nbr, old_hist, old_touch, old_index, width):
    """New half list (start, nbr, hist, touch) with the old contact history carried over;
    ``hist`` has ``width`` columns (:func:`dem.engine.kernel.pair_history_width`).

    One scan of the cells per particle: blocks of LIST_BLOCK particles write their
    neighbours into scratch sized from the old list, then copy them into place; a block
    whose scratch overflows (a region that filled up since) is scanned again straight into
    the list.  The list does not depend on the blocks or the threads.

    ``old_index[i]`` is particle i's index in the old list (-1 if new), so the
    particles may have been reordered since.  A pair stored the other way
    round in the old list has its tangential and rolling springs negated."""
    n = pos.shape[0]
    rmax = 0.0
    for i in range(n):
        rmax = max(rmax, radius[i])
    cell_size = 2.0 * rmax + skin
    lo, dims, n_buckets, hashed, cell_start, cell_items, item_key = bin_particles(pos, cell_size, 4 * n + 64)
    block = LIST_BLOCK
    nblk = (n + block - 1) // block
    cap = _block_capacity(n, block, old_start, old_nbr, old_index)
    scratch = np.empty(cap[nblk], dtype=np.int32)
    counts = np.zeros(n + 1, dtype=np.int64)
    for b in prange(nblk):
        used = cap[b]
        for i in range(b * block, min(n, (b + 1) * block)):
            k = _scan(i, pos, radius, clump, skin, rmax, lo, cell_size, dims, n_buckets, hashed, cell_start,
                      cell_items, item_key, scratch, used, cap[b + 1])
            counts[i + 1] = k
            used += k
    for i in range(n):
        counts[i + 1] += counts[i]
    nbr = np.empty(counts[n], dtype=np.int32)
    hist = np.zeros((counts[n], width))
    ncopy = min(width, old_hist.shape[1])
    nsign = min(6, ncopy)
    touch = np.zeros(counts[n], dtype=np.uint8)
    for b in prange(nblk):
        i0, i1 = b * block, min(n, (b + 1) * block)
        total = counts[i1] - counts[i0]
        if cap[b] + total <= cap[b + 1]:
            for k in range(total):
                nbr[counts[i0] + k] = scratch[cap[b] + k]
        else:
            for i in range(i0, i1):
                _scan(i, pos, radius, clump, skin, rmax, lo, cell_size, dims, n_buckets, hashed, cell_start,
                      cell_items, item_key, nbr, counts[i], counts[i + 1])
        for i in range(i0, i1):
            oi = old_index[i]
            if oi < 0:
                continue
            for k in range(counts[i], counts[i + 1]):
                oj = old_index[nbr[k]]
                if oj < 0:
                    continue
                a = min(oi, oj)
                b2 = max(oi, oj)
                sign = 1.0 if oi < oj else -1.0
                for ko in range(old_start[a], old_start[a + 1]):
                    if old_nbr[ko] == b2:
                        touch[k] = old_touch[ko]
                        for c in range(ncopy):
                            hist[k, c] = old_hist[ko, c]
                        for c in range(nsign):          # shear and rolling springs are directed
                            hist[k, c] *= sign
                        break
    return counts, nbr, hist, touch


@njit(parallel=True, cache=True)
def build_wall_mask(pos, radius, skin, wall_kind, wall_geom, wall_off, wall_hist):
    """Bit w of mask[i] is set if analytic wall w lies within r_i + skin of particle i.

    Meshes have their own candidate lists and are always set.  History of a wall
    out of reach is cleared (the contact cannot still be open).  With more than
    63 walls every bit is set."""
    n = pos.shape[0]
    nwall = wall_kind.shape[0]
    mask = np.zeros(n, dtype=np.int64)
    if nwall > 63:
        mask[:] = -1
        return mask
    for i in prange(n):
        m = 0
        reach = radius[i] + skin
        for w in range(nwall):
            kind = wall_kind[w]
            if kind == PLANE:
                g = wall_geom[w]
                dist = ((pos[i, 0] - g[0] - wall_off[w, 0]) * g[3] + (pos[i, 1] - g[1] - wall_off[w, 1]) * g[4]
                        + (pos[i, 2] - g[2] - wall_off[w, 2]) * g[5])
            elif kind == REVOLUTION:
                dist, nx, ny, nz = revolution_distance(pos[i, 0], pos[i, 1], pos[i, 2], wall_geom[w], wall_off[w])
            else:
                dist = 0.0
            if dist < reach:
                m |= 1 << w
            else:
                for c in range(HIST):
                    wall_hist[i, w, c] = 0.0
        mask[i] = m
    return mask


@njit(parallel=True, cache=True)
def build_mesh_candidates(pos, radius, skin, tri, tri_off):
    """For each particle, the triangles whose bounding box lies within r + skin.

    ``tri_off`` (ntri, 3) is each triangle's current translation."""
    n = pos.shape[0]
    ntri = tri.shape[0]
    counts = np.zeros(n + 1, dtype=np.int64)
    if ntri == 0:
        return counts, np.empty(0, dtype=np.int64)
    tlo = np.empty((ntri, 3))
    thi = np.empty((ntri, 3))
    glo = np.full(3, 1e300)
    ghi = np.full(3, -1e300)
    for t in range(ntri):
        for c in range(3):
            a = min(tri[t, 0, c], min(tri[t, 1, c], tri[t, 2, c])) + tri_off[t, c]
            b = max(tri[t, 0, c], max(tri[t, 1, c], tri[t, 2, c])) + tri_off[t, c]
            tlo[t, c] = a
            thi[t, c] = b
            glo[c] = min(glo[c], a)
            ghi[c] = max(ghi[c], b)
    for phase in range(2):
        if phase == 1:
            for i in range(n):
                counts[i + 1] += counts[i]
            out = np.empty(counts[n], dtype=np.int64)
        else:
            out = np.empty(0, dtype=np.int64)
        for i in prange(n):
            cut = radius[i] + skin
            inside = True
            for c in range(3):
                if pos[i, c] < glo[c] - cut or pos[i, c] > ghi[c] + cut:
                    inside = False
            if not inside:
                continue
            m = 0
            for t in range(ntri):
                ok = True
                for c in range(3):
                    if pos[i, c] < tlo[t, c] - cut or pos[i, c] > thi[t, c] + cut:
                        ok = False
                        break
                if ok:
                    if phase == 1:
                        out[counts[i] + m] = t
                    m += 1
            if phase == 0:
                counts[i + 1] = m
    return counts, out


#: the orders :func:`spatial_order` knows
SPATIAL_ORDERS = ("rows", "morton")


def spatial_order(pos: np.ndarray, cell_size: float, order: str = "rows") -> np.ndarray:
    """Permutation that sorts particles by their cell, so that neighbours lie close in memory.

    ``rows``: cells in row-major order, the axis with the fewest cells fastest and the one
    with the most slowest; a particle's neighbours are then at most about one plane of cells
    away in memory (about 6,000 particles in the 1M-particle bed: they stay in the L2/L3 cache
    between their visits).  ``morton``: a Morton (Z-order) curve of cells; nearer on average
    (median 15 against 27 positions in the 1M bed) but with long jumps at the curve's block
    boundaries (1.6 % of the list entries more than 20,000 positions away), which cost more
    at large N: force pass 183 → 153 ns per particle-step for the 40k bed and 204 → 187 ns for
    the 1M bed with ``rows``, 128 → 125 ns for the 10k bed (one thread, frozen states,
    interleaved)."""
    if order not in SPATIAL_ORDERS:
        raise ValueError(f"order = {order!r}: must be one of {', '.join(SPATIAL_ORDERS)}")
    if pos.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    # cell indices clamped to 21 bits per axis, so that either key stays below 2^63 (a
    # particle far away only shares a cell index with others)
    c = np.minimum(np.floor((pos - pos.min(axis=0)) / cell_size), (1 << 21) - 1).astype(np.int64)
    if order == "rows":
        dims = c.max(axis=0) + 1
        fast, middle, slow = np.argsort(dims, kind="stable")
        key = (c[:, slow] * dims[middle] + c[:, middle]) * dims[fast] + c[:, fast]
        return np.argsort(key, kind="stable")
    c = c.astype(np.uint64)
    key = _spread_bits(c[:, 0]) | (_spread_bits(c[:, 1]) << np.uint64(1)) | (_spread_bits(c[:, 2]) << np.uint64(2))
    return np.argsort(key, kind="stable")


def _spread_bits(v: np.ndarray) -> np.ndarray:
    """Insert two zero bits between each of the low 21 bits of v (Morton encoding)."""
    v = v & np.uint64(0x1FFFFF)
    v = (v | (v << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
    v = (v | (v << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
    v = (v | (v << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
    v = (v | (v << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
    v = (v | (v << np.uint64(2))) & np.uint64(0x1249249249249249)
    return v


def balanced_chunks(nl_start: np.ndarray, n_chunks: int) -> np.ndarray:
    """Split particles into contiguous chunks of about equal work (pairs + 1 each)."""
    n = nl_start.size - 1
    work = nl_start + np.arange(n + 1)
    targets = np.linspace(0, work[-1], n_chunks + 1)
    edges = np.searchsorted(work, targets).astype(np.int64)
    edges[0], edges[-1] = 0, n
    return np.maximum.accumulate(edges)
