"""Cost of the force pass alone on an anchor bed, with or without JKR cohesion.

    python scripts/profile_force_pass.py [SURFACE_ENERGY_J_M2] [REPEATS] [STATE]

Builds the anchor 'settle' problem (dem.bench) with the given particle-particle and
particle-wall surface energy (0: Hertz-Mindlin as the deck), runs 2000 steps so the contacts
form, then calls the force kernel REPEATS times on the frozen state (five rounds) and prints
ns per particle-step (min and median of the rounds), list entries and touching pairs per
particle, and the width of the pair history.  One thread.
"""
import sys
import time

import numpy as np

import dem.bench as B
from dem.engine.batched_pairs import PAIR_PASS_NAMES
from dem.engine.kernel import compute_forces, list_owners


def main(gamma=0.0, repeats=60, state_path="../shared/anchors/bed100ms_10000.txt"):
    sim = B.settle_simulation(B.read_state(state_path), threads=1, surface_energy=gamma)
    sim.run(steps=2000)
    (pos, vel, omega, radius, mass, inertia, material, clump, nl_start, nl_nbr, hist, touch, pos_build, skin,
     wall_kind, wall_geom, wall_mat, wall_off, wall_vel, wall_ref0, wall_ref, wall_hist, motion_t, motion_v,
     motion_n, wall_off_build, tri, tri_wall, mc_start, mc_tri, wall_mask, *rest) = sim._kernel_args()
    E, TR, BETA, MU, MUR, GAM, EPA, RMODEL, RDAMP, batched, uniform = rest[-11:]
    fb, tb, wb = sim._buffers()
    err = np.zeros(4, dtype=np.int64)
    ck = np.empty(nl_nbr.size, np.int32)
    ci = np.empty(nl_nbr.size, np.int32)

    def once():
        compute_forces(pos, vel, omega, radius, mass, inertia, material, nl_start, nl_nbr, hist, touch,
                       wall_kind, wall_geom, wall_mat, wall_off, wall_vel, wall_ref, wall_hist,
                       tri, tri_wall, mc_start, mc_tri, wall_mask, E, TR, BETA, MU, MUR, GAM, EPA, RMODEL,
                       RDAMP, 1e-9, sim._chunks, fb, tb, wb, sim._dirty, ck, ci, *list_owners(nl_start, wall_mask), err, 0, batched, uniform)
    once()
    rounds = []
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(repeats):
            once()
        rounds.append((time.perf_counter() - t) / repeats / sim.n * 1e9)
    print(f"surface energy {gamma} J/m2: {nl_nbr.size / sim.n:.2f} list entries and {touch.sum() / sim.n:.2f} "
          f"touching pairs per particle, pair history {hist.shape[1]} columns; force pass "
          f"{min(rounds):.1f} ns per particle-step (min of 5 rounds), median {np.median(rounds):.1f}; "
          f"{PAIR_PASS_NAMES[batched]} pair pass")


if __name__ == "__main__":
    a = sys.argv[1:]
    main(float(a[0]) if a else 0.0, int(a[1]) if len(a) > 1 else 60, a[2] if len(a) > 2 else
         "../shared/anchors/bed100ms_10000.txt")
