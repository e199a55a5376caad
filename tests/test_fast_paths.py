"""The engine's shortcuts give what the general code gives, bit for bit: the two forms of the
candidate pass (:func:`dem.engine.kernel.pass1_candidates`) and the clean-block path of
:func:`dem.engine.integrator.finish_and_start`."""
import numpy as np

from dem.engine.integrator import clump_block_flags, finish_and_start
from dem.engine.kernel import BLOCK_SHIFT, PASS1_SEGMENT, pass1_candidates


def test_both_forms_of_the_candidate_pass_give_the_list_order_of_the_overlapping_entries():
    rng = np.random.default_rng(7)
    # runs of dense, sparse, empty and dense segments (both forms and both switches between them)
    hit = np.concatenate([rng.random(m) < f for m, f in ((5 * PASS1_SEGMENT, 0.5), (7 * PASS1_SEGMENT + 13, 0.01),
                                                          (3 * PASS1_SEGMENT, 0.0), (4 * PASS1_SEGMENT + 101, 0.4))])
    m = hit.size
    # entry k is the pair (2k, 2k + 1), far from every other pair; it overlaps now, or only
    # touched last step (every fifth candidate), or neither
    owner = (2 * np.arange(m)).astype(np.int32)
    nbr = owner + np.int32(1)
    radius = np.full(2 * m, 1e-3)
    pos = np.zeros((2 * m, 3))
    pos[:, 0] = np.arange(2 * m) * 1.0
    k_hit = np.nonzero(hit)[0]
    touch = np.zeros(m, dtype=np.uint8)
    touch[k_hit[::5]] = 1
    overlapping = np.setdiff1d(k_hit, k_hit[::5])
    pos[nbr[overlapping], 0] = pos[owner[overlapping], 0] + 1.5e-3
    cand_k = np.full(m, -1, np.int32)
    cand_i = np.full(m, -1, np.int32)
    hit_buf = np.empty(PASS1_SEGMENT, np.uint8)
    end = pass1_candidates(0, m, owner, nbr, pos, radius, touch, cand_k, cand_i, hit_buf)
    assert end == k_hit.size
    np.testing.assert_array_equal(cand_k[:end], k_hit)
    np.testing.assert_array_equal(cand_i[:end], owner[k_hit])
    # a chunk's slice that starts and ends inside a segment writes from its own first slot on
    lo, hi = 3 * PASS1_SEGMENT + 5, 12 * PASS1_SEGMENT + 77
    cand_k[:] = -1
    end = pass1_candidates(lo, hi, owner, nbr, pos, radius, touch, cand_k, cand_i, hit_buf)
    expected = k_hit[(k_hit >= lo) & (k_hit < hi)]
    assert end - lo == expected.size
    np.testing.assert_array_equal(cand_k[lo:end], expected)
    assert (cand_k[:lo] == -1).all()


def _finish_state(seed, n=1000, threads=2):
    rng = np.random.default_rng(seed)
    nblocks = (n >> BLOCK_SHIFT) + 1
    fbuf = np.zeros((threads, n, 3))
    tbuf = np.zeros((threads, n, 3))
    dirty = np.zeros((threads, nblocks), np.uint8)
    for u in range(threads):
        for b in rng.choice(nblocks, 3, replace=False):
            dirty[u, b] = 1
            rows = rng.integers(b << BLOCK_SHIFT, min(n, (b + 1) << BLOCK_SHIFT), 10)
            fbuf[u, rows] = rng.normal(0, 1e-3, (10, 3))
            tbuf[u, rows[:5]] = rng.normal(0, 1e-9, (5, 3))
    vel = rng.normal(0, 0.1, (n, 3))
    vel[::7, 0] = -0.0                      # the sign of a zero must come out as the general path leaves it
    vel[::11, 1] = 0.0
    return {"fbuf": fbuf, "tbuf": tbuf, "dirty": dirty, "pos": rng.random((n, 3)) * 1e-2, "vel": vel,
            "omega": rng.normal(0, 1.0, (n, 3)), "mass": rng.uniform(1e-7, 2e-7, n),
            "inertia": rng.uniform(1e-14, 2e-14, n), "chunks": np.array([0, 437, n], np.int64)}


def _finish(s, clump_blocks, start_next=True):
    h, dt = 5e-7, 1e-6
    n = s["pos"].shape[0]
    err = np.zeros(4, np.int64)
    force, torque = np.zeros((n, 3)), np.zeros((n, 3))
    vmax = finish_and_start(s["fbuf"], s["tbuf"], s["dirty"], s["chunks"], force, torque, s["pos"], s["vel"],
                            s["omega"], h / s["mass"], h / s["inertia"], np.full(n, -1, np.int64), clump_blocks,
                            -0.0, -0.2, -9.81, h, dt, start_next, err, 41)   # g_x = -0.0: signs of zeros
    return vmax, err, force, torque


def test_clean_blocks_are_finished_bit_for_bit_as_the_general_path_finishes_them():
    for start_next in (True, False):
        for with_nan in (False, True):
            fast, general = _finish_state(3), _finish_state(3)
            if with_nan:                                      # in a block no chunk flagged
                general["vel"][500, 2] = fast["vel"][500, 2] = np.nan
                assert not fast["dirty"][:, 500 >> BLOCK_SHIFT].any()
            nb = fast["dirty"].shape[1]
            vmax, err, force, torque = _finish(fast, np.zeros(nb, np.uint8), start_next)
            # every block takes the general path
            vmax_g, err_g, force_g, torque_g = _finish(general, np.ones(nb, np.uint8), start_next)
            for key in ("pos", "vel", "omega", "fbuf", "tbuf"):
                np.testing.assert_array_equal(fast[key], general[key])
                assert np.array_equal(np.signbit(fast[key]), np.signbit(general[key]))   # zeros' signs too
            np.testing.assert_array_equal(err, err_g)
            if with_nan and start_next:
                assert tuple(err[:3]) == (1, 42, 500)      # the NaN found, at its particle and step
            else:
                assert not err.any()
                assert vmax == vmax_g and (vmax > 0) == start_next
            np.testing.assert_array_equal(force, force_g)
            np.testing.assert_array_equal(torque, torque_g)
            assert not fast["fbuf"].any() and not fast["tbuf"].any()    # every row read is zero again


def test_clump_block_flags_mark_the_blocks_that_hold_members():
    clump = np.full(300, -1, np.int64)
    clump[[5, 130, 131]] = [0, 1, 1]
    flags = clump_block_flags(clump, (300 >> BLOCK_SHIFT) + 1)
    assert list(np.nonzero(flags)[0]) == sorted({5 >> BLOCK_SHIFT, 130 >> BLOCK_SHIFT})
