"""Cost of a funnel pour from a campaign run's checkpoint: contact-by-contact against batched pass.

    python scripts/profile_pour.py CHECKPOINT FACTORS_JSON [ROUNDS] [STEPS]

CHECKPOINT is a repose run's ``aor_checkpoint.h5`` (a running campaign keeps one per run in
``<campaign>.runs/.<run>.checkpoint/``; copy it first, it is rewritten every minute), FACTORS_JSON
the run's factor levels as ``dibble report --runs`` lists them, e.g.
'{"A":1.04,"B":0.1,"C":0.75,"D":0.2,"E":0.02,"F":0.12,"G":3.5}' (fidelity ``standard``).
Two copies of the pour are restored, one on the contact-by-contact pair pass, one on the
default; they run ROUNDS alternating stretches of STEPS steps each (one thread), and the
script prints JSON: the state, microseconds per step (minimum and all rounds) per pass, the
ratio of the minima and the median of the paired ratios, and the share of the step spent
rebuilding the neighbour lists.
"""
import json
import sys
import time

from dem.calibration.responses import AorResponse
from dem.experiments.angle_of_repose import build_funnel
from dem.experiments.common import Collector, load_checkpoint, scaled_parameters
from dem.experiments.fidelity import get_fidelity


def restore(checkpoint, factors, fidelity="standard", seed=0):
    """The funnel simulation of the run, at its checkpoint (built as run_aor builds it)."""
    fid = get_fidelity(fidelity)
    p = fid.aor
    _, sim_ps = scaled_parameters(AorResponse.parameters(factors), p.size_scale, fid.cohesion_scaling)
    sim, _ = build_funnel(sim_ps, p, seed, 1)
    load_checkpoint(checkpoint, sim, Collector())
    for f in sim.factories:
        f.prime(sim)
    sim._check_dt()
    return sim


def main(checkpoint, factors, rounds=16, steps=200):
    sims = {"general": restore(checkpoint, factors), "auto": restore(checkpoint, factors)}
    sims["general"].pair_pass = "general"
    for s in sims.values():
        s.run(steps=20)
    times = {k: [] for k in sims}
    rebuild_s = {k: 0.0 for k in sims}
    for _ in range(rounds):
        for k, s in sims.items():
            orig = s._rebuild
            spent = [0.0]

            def timed(orig=orig, spent=spent):
                t = time.perf_counter()
                orig()
                spent[0] += time.perf_counter() - t
            s._rebuild = timed
            t0, s0 = time.perf_counter(), s.step
            s.run(steps=steps)
            times[k].append((time.perf_counter() - t0) / (s.step - s0) * 1e6)
            rebuild_s[k] += spent[0]
            del s._rebuild
    paired = sorted(g / a for g, a in zip(times["general"], times["auto"]))
    sim = sims["auto"]
    print(json.dumps({
        "checkpoint": str(checkpoint), "sim_time_s": sim.time, "spheres": sim.n, "clumps": sim.n_clumps,
        "list_entries": int(sim._nl[1].size), "touching_pairs": int(sim._nl[3].sum()),
        "pair_pass_auto": sim.engine_info()["pair_pass"],
        "step_us_min": {k: min(v) for k, v in times.items()},
        "step_us_all": times,
        "ratio_of_minima": min(times["general"]) / min(times["auto"]),
        "median_paired_ratio": paired[len(paired) // 2],
        "rebuild_share": {k: rebuild_s[k] / (sum(times[k]) * steps * 1e-6) for k in sims},
    }, indent=2))


if __name__ == "__main__":
    a = sys.argv[1:]
    if len(a) < 2:
        sys.exit(__doc__)
    main(a[0], json.loads(a[1]), int(a[2]) if len(a) > 2 else 16, int(a[3]) if len(a) > 3 else 200)
