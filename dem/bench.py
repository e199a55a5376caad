"""The 'settle' benchmark of ../shared/anchors, run exactly as the LIGGGHTS deck.

State files: ``id x y z d [vx vy vz wx wy wz]`` with a header giving N (and L
for the gas state; for bed states L = 0.27 mm x sqrt(N)).  Box x, y in [0, L]
with plane walls at x = 0, L, y = 0, L, z = 0; E = 28 MPa, nu = 0.4,
rho = 632 kg/m3; walls E = 193 GPa, nu = 0.3; pp e = 0.5448, mu = 0.62,
mu_r = 0.0349; pw e = 0.16, mu = 0.25, mu_r = 0.0233 (CDT); dt = 1e-6 s,
skin 0.3 mm.
"""
from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from .engine.batched_pairs import PAIR_PASS_NAMES
from .geometry.walls import Box
from .io import library_versions
from .contact.law import LIGGGHTS_FORMS
from .materials import Interaction, InteractionTable, Material

PARTICLE = Material.from_youngs("particle", 2.8e7, 0.4, 632.0)
WALL = Material.from_youngs("wall", 1.93e11, 0.3, 7850.0)


def read_state(path) -> dict:
    path = Path(path)
    with open(path) as fh:
        header = fh.readline()
    m_n = re.search(r"N=(\d+)", header)
    if not m_n:
        raise ValueError(f"{path}: header line must give N=...")
    n = int(m_n.group(1))
    m_l = re.search(r"\bL=(\S+)", header)
    box = float(m_l.group(1)) if m_l else 0.27e-3 * math.sqrt(n)
    data = np.loadtxt(path, comments="#")
    if data.ndim != 2 or data.shape[0] != n or data.shape[1] not in (5, 11):
        raise ValueError(f"{path}: expected {n} rows of 5 or 11 columns, got {data.shape}")
    order = np.argsort(data[:, 0], kind="stable")
    data = data[order]
    out = {"n": n, "box": box, "pos": data[:, 1:4], "radius": 0.5 * data[:, 4]}
    if data.shape[1] == 11:
        out["vel"], out["omega"] = data[:, 5:8], data[:, 8:11]
    return out


def tile_state(state: dict, k: int) -> dict:
    """The state repeated k x k times side by side in x and y (box k L): a bed of k^2 N
    particles with the same depth and packing, for the cost per particle-step at large N."""
    if not (isinstance(k, int) and k >= 1):
        raise ValueError(f"tile = {k!r} must be an integer >= 1")
    L = state["box"]
    shifts = np.array([(a * L, b * L, 0.0) for a in range(k) for b in range(k)])
    out = {"n": state["n"] * k * k, "box": k * L,
           "pos": (state["pos"][None, :, :] + shifts[:, None, :]).reshape(-1, 3),
           "radius": np.tile(state["radius"], k * k)}
    for key in ("vel", "omega"):
        if key in state:
            out[key] = np.tile(state[key], (k * k, 1))
    return out


def load_state(path, tile: int = 1) -> dict:
    """:func:`read_state`, repeated ``tile`` x ``tile`` times (:func:`tile_state`) if tile > 1."""
    state = read_state(path)
    return tile_state(state, tile) if tile != 1 else state


def settle_simulation(state: dict, threads: int | None = None, surface_energy: float = 0.0):
    """The anchor deck's settle problem; ``surface_energy`` [J/m2] > 0 adds JKR cohesion to
    both pairs (for profiling the cohesive contact path; the anchor deck itself has none)."""
    from .engine.simulation import Simulation
    table = InteractionTable([PARTICLE, WALL])
    # LIGGGHTS' forms (``rolling_friction cdt``), which the benchmark deck runs
    table.set("particle", "particle", Interaction(0.62, 0.0349, 0.5448, surface_energy=surface_energy, **LIGGGHTS_FORMS))
    table.set("particle", "wall", Interaction(0.25, 0.0233, 0.16, surface_energy=surface_energy, **LIGGGHTS_FORMS))
    sim = Simulation(table, gravity=(0, 0, -9.81), dt=1e-6, skin=3e-4, threads=threads)
    L = state["box"]
    sim.add_walls(Box((0, 0, 0), (L, L, 1.0), open_top=True, material="wall"))
    sim.add_spheres(state["pos"], state["radius"], "particle", state.get("vel"), state.get("omega"))
    return sim


def frozen_force_pass(sim):
    """The force kernel on ``sim``'s present state as a callable, to time the pass alone
    (scripts/profile_force_pass.py, scripts/cache_residency.py): returns ``(once, arrays)``;
    ``once()`` computes the forces once (contact history advanced by dt = 1e-9 s) on the lists
    as built, and ``arrays`` names every array the pass reads or writes."""
    from .engine.kernel import compute_forces, list_owners
    (pos, vel, omega, radius, mass, inertia, material, clump, nl_start, nl_nbr, hist, touch, pos_build, skin,
     wall_kind, wall_geom, wall_mat, wall_off, wall_vel, wall_ref0, wall_ref, wall_hist, motion_t, motion_v,
     motion_n, wall_off_build, tri, tri_wall, mc_start, mc_tri, wall_mask, *rest) = sim._kernel_args()
    E, TR, BETA, MU, MUR, GAM, EPA, LAW, RDAMP, batched, uniform = rest[-11:]
    fb, tb, wb = sim._buffers()
    err = np.zeros(4, dtype=np.int64)
    ck = np.empty(nl_nbr.size, np.int32)
    ci = np.empty(nl_nbr.size, np.int32)
    owner, wall_list = list_owners(nl_start, wall_mask)

    def once():
        compute_forces(pos, vel, omega, radius, mass, inertia, material, nl_start, nl_nbr, hist, touch,
                       wall_kind, wall_geom, wall_mat, wall_off, wall_vel, wall_ref, wall_hist,
                       tri, tri_wall, mc_start, mc_tri, wall_mask, E, TR, BETA, MU, MUR, GAM, EPA, LAW,
                       RDAMP, 1e-9, sim._chunks, fb, tb, wb, sim._dirty, ck, ci, owner, wall_list, err, 0,
                       batched, uniform)

    arrays = {"pos": pos, "vel": vel, "omega": omega, "radius": radius, "mass": mass, "inertia": inertia,
              "material": material, "nl_start": nl_start, "nl_nbr": nl_nbr, "hist": hist, "touch": touch,
              "wall_hist": wall_hist, "wall_mask": wall_mask, "force_buffers": fb, "torque_buffers": tb,
              "cand_k": ck, "cand_i": ci, "owner": owner, "wall_list": wall_list}
    return once, arrays


def run_bench(state_path, steps: int, threads: int | None = None, warmup: int = 1000,
              pair_pass: str = "auto", tile: int = 1, surface_energy: float = 0.0) -> dict:
    """Warm-up steps (includes Numba compilation) then ``steps`` timed steps; ``pair_pass``
    "general" times the contact-by-contact pair pass even where the batched one applies;
    ``tile`` k > 1 runs the state repeated k x k times (:func:`tile_state`);
    ``surface_energy`` [J/m2] > 0 adds JKR cohesion to the deck (:func:`settle_simulation`)."""
    if not (math.isfinite(surface_energy) and 0.0 <= surface_energy <= 100.0):
        raise ValueError(f"surface_energy = {surface_energy!r} J/m2 is outside the allowed range [0, 100]")
    state = load_state(state_path, tile)
    t0 = time.perf_counter()
    sim = settle_simulation(state, threads, surface_energy=surface_energy)
    sim.pair_pass = pair_pass
    mode, _ = sim._pair_pass_args()
    sim.run(steps=warmup)
    compile_and_warm = time.perf_counter() - t0
    t1 = time.perf_counter()
    sim.run(steps=steps)
    wall = time.perf_counter() - t1
    return {"particles": sim.n, "steps": steps, "threads": sim.threads, "wall_s": wall,
            "particle_steps_per_s": sim.n * steps / wall, "kinetic_energy_J": sim.kinetic_energy(),
            "bed_height_m": 2.0 * sim.centre_of_mass_height(), "warmup_steps": warmup,
            "warmup_and_compile_s": compile_and_warm, "rebuilds": sim.rebuilds,
            "pair_pass": PAIR_PASS_NAMES[mode], "tile": tile, "surface_energy_J_m2": surface_energy,
            "state": str(state_path)}


def run_liggghts(state_path, steps: int, threads: int = 1, warmup: int = 1000, deck_dir=None) -> dict:
    """Run the anchor deck with LIGGGHTS on the same state; parse its loop time."""
    exe = shutil.which("liggghts")
    if exe is None:
        raise FileNotFoundError("liggghts is not installed (apt-get install liggghts)")
    state_path = Path(state_path).resolve()
    deck_dir = Path(deck_dir or state_path.parent)
    data = state_path.with_suffix(".data")
    st = read_state(state_path)
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "log.liggghts"
        cmd = ([exe] if threads == 1 else ["mpirun", "--allow-run-as-root", "-np", str(threads), exe]) + [
            "-in", str(deck_dir / "in.settle"), "-var", "N", str(st["n"]), "-var", "L", repr(st["box"]),
            "-var", "WARM", str(warmup), "-var", "STEPS", str(steps), "-var", "DATA", str(data),
            "-var", "THERMO", str(max(steps // 4, 1)), "-log", str(log), "-screen", "none"]
        subprocess.run(cmd, cwd=tmp, check=True, capture_output=True, env={"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"})
        text = log.read_text()
    loops = re.findall(r"Loop time of (\S+) on (\d+) procs for (\d+) steps", text)
    wall = float(loops[-1][0])
    thermo = [l.split() for l in text.splitlines() if re.match(r"^\s*\d+\s+\d+\s+\S+\s+\S+\s+\S+\s+\S+\s*$", l)]
    last = thermo[-1]
    return {"engine": "liggghts", "particles": st["n"], "steps": steps, "threads": threads, "wall_s": wall,
            "particle_steps_per_s": st["n"] * steps / wall, "kinetic_energy_J": float(last[2]) + float(last[3]),
            "bed_height_m": float(last[4])}


#: timed steps per anchor state in the side-by-side table (the dense beds are where time
#: is spent in contacts; the gas states time only the start of the gas-to-bed segment)
DEFAULT_COMPARE_STEPS = {"bed100ms_10000.txt": 20000, "bed100ms_40000.txt": 5000,
                         "init_10000.txt": 20000, "init_40000.txt": 5000}


def default_compare_steps(state) -> int:
    return DEFAULT_COMPARE_STEPS.get(Path(state).name, 5000)


def compare(states, steps_for=default_compare_steps, threads_list=(1, 2), repeats: int = 1,
            progress=None) -> list[dict]:
    """Dibble and LIGGGHTS side by side, one row per (state, threads).

    The two engines alternate, ``repeats`` times each; a row reports the median
    of each engine's repeats and keeps every measurement, and also the ratio of each
    pair of neighbouring runs (``paired_ratios``, their median ``paired_ratio``): a host
    whose speed drifts during the comparison moves both runs of a pair alike.  ``progress(line)``, if
    given, receives one line per finished pair of runs (the command prints them
    on stderr, so a long comparison shows where it is and what it measured)."""
    if repeats < 1:
        raise ValueError(f"repeats = {repeats} must be >= 1")
    versions = library_versions()
    rows = []
    for state in states:
        steps = steps_for(state)
        for t in threads_list:
            started = datetime.now(timezone.utc).isoformat(timespec="seconds")
            ours, theirs = [], []
            for i in range(repeats):
                ours.append(run_bench(state, steps, threads=t))
                theirs.append(run_liggghts(state, steps, threads=t))
                if progress is not None:
                    progress(f"{Path(state).name}, {t} thread(s), run {i + 1}/{repeats}: Dibble "
                             f"{ours[-1]['particle_steps_per_s'] / 1e6:.2f}, LIGGGHTS "
                             f"{theirs[-1]['particle_steps_per_s'] / 1e6:.2f} M particle-steps/s")
            o = [r["particle_steps_per_s"] for r in ours]
            g = [r["particle_steps_per_s"] for r in theirs]
            pairs = [a / b for a, b in zip(o, g)]
            rows.append({"state": Path(state).name, "threads": t, "steps": steps, "repeats": repeats,
                         "dibble_psps": float(np.median(o)), "liggghts_psps": float(np.median(g)),
                         "speed_ratio": float(np.median(o) / np.median(g)),
                         "paired_ratios": pairs, "paired_ratio": float(np.median(pairs)),
                         "dibble_psps_all": o, "liggghts_psps_all": g,
                         "dibble_bed_height_m": ours[-1]["bed_height_m"],
                         "liggghts_bed_height_m": theirs[-1]["bed_height_m"],
                         "dibble_ke_J": ours[-1]["kinetic_energy_J"], "liggghts_ke_J": theirs[-1]["kinetic_energy_J"],
                         "dibble_pair_pass": ours[-1].get("pair_pass"),
                         "started_utc": started, "finished_utc": datetime.now(timezone.utc).isoformat(
                             timespec="seconds"), "versions": versions})
    return rows


def scaling(sizes, threads: int = 1, repeats: int = 5, particle_steps: float = 5e7, warmup: int = 200,
            progress=None) -> dict:
    """Cost per particle-step against size, all sizes in one process, their timed runs alternated.

    ``sizes`` is a list of (state file, tile); each simulation is built and warmed (``warmup``
    steps) first, then every round runs each one for about ``particle_steps`` particle-steps
    (at least 20 steps), in turn.  On a host whose speed drifts, the runs of one round see
    the same host, so each round's ratio of a size's cost to the first size's
    (``paired_ratios``) is the measurement that counts; their medians are ``cost_ratio``."""
    if repeats < 1:
        raise ValueError(f"repeats = {repeats} must be >= 1")
    if not (1e5 <= particle_steps <= 1e10):
        raise ValueError(f"particle_steps = {particle_steps!r} is outside the allowed range [1e5, 1e10]")
    if not sizes:
        raise ValueError("sizes: give at least one (state, tile)")
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    sims = []
    for state_path, tile in sizes:
        sim = settle_simulation(load_state(state_path, tile), threads)
        sim.run(steps=warmup)
        sims.append(sim)
    steps = [max(20, int(round(particle_steps / sim.n))) for sim in sims]
    ns = [[] for _ in sims]
    for r in range(repeats):
        for v, (sim, k) in enumerate(zip(sims, steps)):
            t = time.perf_counter()
            sim.run(steps=k)
            ns[v].append((time.perf_counter() - t) / (k * sim.n) * 1e9)
        if progress is not None:
            progress(f"round {r + 1}/{repeats}: " + ", ".join(
                f"{sim.n} particles {x[-1]:.1f} ns" for sim, x in zip(sims, ns)) + " per particle-step")
    rows = []
    for v, ((state_path, tile), sim) in enumerate(zip(sizes, sims)):
        pairs = [a / b for a, b in zip(ns[v], ns[0])]
        rows.append({"state": Path(state_path).name, "tile": tile, "particles": sim.n, "steps_per_run": steps[v],
                     "ns_per_particle_step": ns[v], "median_ns": float(np.median(ns[v])),
                     "min_ns": float(min(ns[v])), "paired_ratios": pairs, "cost_ratio": float(np.median(pairs)),
                     "bed_height_m": 2.0 * sim.centre_of_mass_height(), "rebuilds": sim.rebuilds})
    return {"threads": sims[0].threads, "repeats": repeats, "particle_steps_per_run": particle_steps,
            "sizes": rows, "max_cost_ratio": max(r["cost_ratio"] for r in rows),
            "started_utc": started, "finished_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "versions": library_versions()}


def markdown_table(rows) -> str:
    lines = ["| state (steps timed) | threads | Dibble M p-steps/s | LIGGGHTS M p-steps/s | Dibble / LIGGGHTS "
             "| pairs: median (each) | bed height Dibble / LIGGGHTS [mm] |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        pairs = ", ".join(f"{x:.2f}" for x in r["paired_ratios"])
        lines.append(f"| {r['state'].removesuffix('.txt')} ({r['steps']}) | {r['threads']} | "
                     f"{r['dibble_psps'] / 1e6:.2f} | {r['liggghts_psps'] / 1e6:.2f} | **{r['speed_ratio']:.2f}** | "
                     f"{r['paired_ratio']:.2f} ({pairs}) | "
                     f"{r['dibble_bed_height_m'] * 1e3:.4f} / {r['liggghts_bed_height_m'] * 1e3:.4f} |")
    return "\n".join(lines)


def dumps(obj) -> str:
    return json.dumps(obj, indent=2)
