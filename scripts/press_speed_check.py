"""Speed independence of Z_S: the same settled bed pressed at two press speed-ups, per seed
(the check of docs/convergence.md).

    python scripts/press_speed_check.py FIDELITY DEPTH_MM SPEED_MM_S SPEEDUP_A SPEEDUP_B SEED [SEED ...] [--out DIR]

For every seed the preset's bed is settled once (cached) and pressed with the head moving
SPEEDUP_A and SPEEDUP_B times faster than SPEED_MM_S; both presses start from the same bed, so
each seed gives one paired difference.  Writes DIR/s{seed}_x{speedup}.h5 (+ PNGs) and prints one
JSON line per press and a summary line with the mean paired difference of Z_S and its standard
error.
"""
import dataclasses
import json
import sys
from pathlib import Path

from _script_args import mean_and_se, pop_option
from dem.experiments.fidelity import get_fidelity
from dem.experiments.pressing import run_press


def main(argv):
    out, argv = pop_option(argv, "--out", "runs/press_speed_check")
    out_dir = Path(out)
    if len(argv) < 6:
        raise SystemExit(__doc__)
    fid = get_fidelity(argv[0])
    depth, speed, sa, sb = float(argv[1]), float(argv[2]), float(argv[3]), float(argv[4])
    seeds = [int(s) for s in argv[5:]]
    out_dir.mkdir(parents=True, exist_ok=True)
    diffs = []
    for seed in seeds:
        zs = {}
        for speedup in (sa, sb):
            f = dataclasses.replace(fid, press=dataclasses.replace(fid.press, press_speedup=speedup))
            r = run_press(depth, speed, "xia2025", f, seed, out_dir / f"s{seed}_x{speedup:g}.h5")
            zs[speedup] = r["mean_depth_mm"]
            print(json.dumps({"seed": seed, "press_speedup": speedup, "mean_depth_mm": r["mean_depth_mm"],
                              "centre_depth_mm": r["centre_depth_mm"], "wall_time_s": r["wall_time_s"]}),
                  flush=True)
        diffs.append(zs[sb] - zs[sa])
    mean, se = mean_and_se(diffs)
    print(json.dumps({"summary": f"Z_S(x{sb:g}) - Z_S(x{sa:g})", "paired_differences_mm": diffs,
                      "mean_mm": mean, "standard_error_mm": se, "seeds": seeds}), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
