"""Z_S against the coarse-graining factor of the pressing bed (the grain check of
docs/convergence.md).

    python scripts/press_grain_check.py FIDELITY DEPTH_MM SPEED_MM_S SIZE_SCALE SEED [SEED ...] [--out DIR]

Presses one hole per seed with the preset's pressing set-up but its particles coarse-grained
SIZE_SCALE times (the preset's own factor is e.g. 2.5 at standard); every other preset field is
kept.  Writes DIR/s{seed}_cg{SIZE_SCALE}.h5 (+ PNGs) and prints one JSON line per press (Z_S,
centre depth, particles, wall time) and a summary line with the mean and its standard error.
"""
import dataclasses
import json
import sys
from pathlib import Path

from _script_args import mean_and_se, pop_option
from dem.experiments.fidelity import get_fidelity
from dem.experiments.pressing import run_press


def main(argv):
    out, argv = pop_option(argv, "--out", "runs/press_grain_check")
    out_dir = Path(out)
    if len(argv) < 5:
        raise SystemExit(__doc__)
    fid = get_fidelity(argv[0])
    depth, speed, scale = float(argv[1]), float(argv[2]), float(argv[3])
    seeds = [int(s) for s in argv[4:]]
    fid = dataclasses.replace(fid, press=dataclasses.replace(fid.press, size_scale=scale))
    out_dir.mkdir(parents=True, exist_ok=True)
    zs = []
    for seed in seeds:
        r = run_press(depth, speed, "xia2025", fid, seed, out_dir / f"s{seed}_cg{scale:g}.h5")
        zs.append(r["mean_depth_mm"])
        print(json.dumps({"seed": seed, "size_scale": scale, "mean_depth_mm": r["mean_depth_mm"],
                          "centre_depth_mm": r["centre_depth_mm"], "measured_mean_depth_mm": r["measured_mean_depth_mm"],
                          "max_force_N": r["max_force_N"], "particles": r["particles"],
                          "wall_time_s": r["wall_time_s"]}), flush=True)
    mean, se = mean_and_se(zs)
    print(json.dumps({"summary": f"Z_S at size_scale {scale:g}", "mean_depth_mm": zs, "mean_mm": mean,
                      "standard_error_mm": se, "seeds": seeds}), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
