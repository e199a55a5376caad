"""One funnel repose run with changed factors or preset fields (the sensitivity runs of
docs/convergence.md).

    python scripts/repose_sensitivity.py NAME FIDELITY [A..G=value ...] [preset_field=value ...]
        [rolling_model=... jkr_form=... rolling_load=...] [wall_surface_energy_J_m2=...] [table_surface_energy_J_m2=...] [--out DIR] [--seed K] [--threads T]

Factors not given take the xia2025 values; preset fields are those of
:class:`dem.experiments.fidelity.AorPreset` (e.g. ``drop_height_m=0.02``, ``n_particles=6000``);
the contact sub-models (:mod:`dem.contact.law`) default to the reference code's forms.
Writes DIR/NAME.h5 (+ .xdmf, .png) and prints one JSON line with the angle, the pile and
``held_in_funnel_fraction``.
"""
import dataclasses
import json
import sys
import time
from pathlib import Path

from _script_args import pop_option
from dem.experiments.angle_of_repose import run_aor
from dem.experiments.fidelity import get_fidelity
from dem.io import read_group
from dem.parameter_sets import NAMED_EXTRAS, load_parameters


def main(argv):
    out, argv = pop_option(argv, "--out", "runs/repose_sensitivity")
    seed, argv = pop_option(argv, "--seed", 0)
    threads, argv = pop_option(argv, "--threads", 1)
    out_dir, seed = Path(out), int(seed)
    if len(argv) < 2:
        raise SystemExit(__doc__)
    name, fid = argv[0], get_fidelity(argv[1])
    factors, preset, forms = {}, {}, {}
    for kv in argv[2:]:
        key, value = kv.split("=", 1)
        if key in "ABCDEFG" and len(key) == 1:
            factors[key] = float(value)
        elif key in NAMED_EXTRAS:
            forms[key] = value
        elif key in ("wall_surface_energy_J_m2", "table_surface_energy_J_m2"):
            forms[key] = float(value)
        elif key in {f.name for f in dataclasses.fields(fid.aor)}:
            preset[key] = type(getattr(fid.aor, key))(value)
        else:
            raise SystemExit(f"{key}: neither a factor A..G, a field of AorPreset nor one of {', '.join(NAMED_EXTRAS)}")
    fid = dataclasses.replace(fid, aor=dataclasses.replace(fid.aor, **preset))
    params = {"factors": {**load_parameters("xia2025").factors, **factors}, **forms}
    out = out_dir / f"{name}.h5"
    t0 = time.time()
    r = run_aor(params, fid, seed=seed, out=out, threads=int(threads))
    details = json.loads(read_group(out, "summary")["details_json"])
    m = json.loads(read_group(out, "measurement")["json"])
    print(json.dumps({"case": name, "seed": seed, "factors": factors, "preset": preset, "forms": forms,
                      "angle_deg": round(r["angle_of_repose_deg"], 2), "front_view_deg": round(r["front_view_deg"], 2),
                      "views_sd_deg": round(r["views_sd_deg"], 2), "left_deg": round(r["left_deg"], 2),
                      "right_deg": round(r["right_deg"], 2), "sim_time_s": round(r["sim_time_s"], 3),
                      "wall_time_s": round(time.time() - t0, 1), "at_rest": details["at_rest"],
                      "pile_particles": details["pile_particles"],
                      "held_in_funnel_fraction": round(details["held_in_funnel_fraction"], 3),
                      "pile_height_mm": round(m["pile_height_mm"], 1), "base_width_mm": round(m["base_width_mm"], 1)}))


if __name__ == "__main__":
    main(sys.argv[1:])
