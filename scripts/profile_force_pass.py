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


def main(gamma=0.0, repeats=60, state_path="../shared/anchors/bed100ms_10000.txt"):
    sim = B.settle_simulation(B.read_state(state_path), threads=1, surface_energy=gamma)
    sim.run(steps=2000)
    once, arrays = B.frozen_force_pass(sim)
    nl_nbr, touch, hist = arrays["nl_nbr"], arrays["touch"], arrays["hist"]
    batched = sim._pair_pass_args()[0]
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
