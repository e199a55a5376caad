"""The settling demo: substrate rained into a steel box comes to rest.

``run_settle`` writes an HDF5 result with an XDMF sidecar (open the .xdmf in
ParaView).  With a ``checkpoint_dir`` (the service's ``settle`` job gives one) it
checkpoints every output interval and resumes from the last checkpoint when a
killed job is re-queued; frames already computed are kept on disk beside the
checkpoint and go into the final file, so nothing computed is lost.  A run ended
early by ``should_stop`` writes no result file (it raises ``Stopped``; the job
runner turns that into ``Cancelled``): a result file is a finished run.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from . import substrate
from .engine.simulation import Simulation
from .factory import BoxRegion, Factory
from .geometry.walls import Box
from .io import ResultWriter, read_checkpoint, write_checkpoint
from .parameter_sets import load_parameters


def build_settle(n_particles: int = 1000, seed: int = 0, params="xia2025", threads: int = 1,
                 box_mm: float | None = None) -> tuple[Simulation, dict]:
    if not 10 <= n_particles <= 200_000:
        raise ValueError(f"n_particles = {n_particles} is outside the allowed range [10, 200000]")
    ps = load_parameters(params)
    table = substrate.interaction_table(ps)
    sim = Simulation(table, threads=threads)
    side = (box_mm or max(8.0, 1.1 * n_particles ** (1 / 3))) * 1e-3
    height = 2.0 * side + n_particles * 2.0e-9 / side ** 2     # room for loose insertion
    sim.add_walls(Box((0, 0, 0), (side, side, height + side), open_top=True))
    fac = Factory(substrate.templates("mass"), BoxRegion((0, 0, 0), (side, side, height)),
                  total=n_particles, by="count", rate_per_s=n_particles / 1e-3, interval_s=1e-3, seed=seed)
    sim.add_factory(fac)
    spec = {"n_particles": n_particles, "seed": seed, "params": ps.to_dict(), "threads": threads,
            "box_side_m": side}
    return sim, spec


def run_settle(out, n_particles=1000, sim_time_s=0.1, seed=0, params="xia2025", threads=1, frames=10,
               progress=None, should_stop=None, checkpoint_dir=None) -> dict:
    """Run the demo and write ``out`` (.h5) + sidecar; returns a JSON summary."""
    if not 0 < sim_time_s <= 2:
        raise ValueError(f"sim_time_s = {sim_time_s} is outside the allowed range (0, 2]")
    t_start = time.perf_counter()
    sim, spec = build_settle(n_particles, seed, params, threads)
    spec["sim_time_s"] = sim_time_s
    ck_dir = Path(checkpoint_dir) if checkpoint_dir else None
    frame_dir = ck_dir / "frames" if ck_dir else None
    frames_mem: list = []
    ck_file = ck_dir / "settle_checkpoint.h5" if ck_dir else None
    resumed_from = 0.0
    sim._check_dt(radius=0.5 * 0.8e-3 * 0.375, material=0)
    total_steps = int(round(sim_time_s / sim.dt))
    every = max(1, total_steps // frames)
    if ck_file is not None and ck_file.exists():
        state, scalars = read_checkpoint(ck_file)
        sim.add_factory  # factories already attached by build_settle
        _ensure_particles(sim, state)
        sim.restore_state(state, scalars)
        resumed_from = sim.time

    def on_output(s):
        frame = (s.time, s.step, s.snapshot(), s.wall_force.copy(), s.kinetic_energy())
        if frame_dir is not None:
            frame_dir.mkdir(parents=True, exist_ok=True)
            np.savez(frame_dir / f"{s.step:010d}.npz", time=frame[0], step=frame[1], wall=frame[3], ke=frame[4],
                     **frame[2])
            state, scalars = s.checkpoint_state()
            write_checkpoint(ck_file, state, scalars)
        else:
            frames_mem.append(frame)
        if progress:
            progress(min(1.0, s.step / total_steps), "settle")

    remaining = total_steps - sim.step
    if remaining > 0:
        done = sim.run(steps=remaining, output_every=every, on_output=on_output,
                       stop_when=(lambda s: bool(should_stop and should_stop())))
        if done < remaining:
            from .experiments.common import Stopped
            raise Stopped(f"settle: stopped on request at t = {sim.time:.4f} s of {sim_time_s:g} s")
    if frame_dir is not None:
        frames_mem = []
        for f in sorted(frame_dir.glob("*.npz")):
            z = np.load(f)
            arrays = {k: z[k] for k in z.files if k not in ("time", "step", "wall", "ke")}
            frames_mem.append((float(z["time"]), int(z["step"]), arrays, z["wall"], float(z["ke"])))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    n_free = int((sim.a["clump"] < 0).sum())
    summary = {"particles": n_free + sim.n_clumps, "spheres": sim.n, "clumps": sim.n_clumps, "sim_time_s": sim.time, "steps": sim.step,
               "dt_s": sim.dt, "kinetic_energy_J": sim.kinetic_energy(),
               "bed_height_m": 2 * sim.centre_of_mass_height(), "resumed_from_s": resumed_from,
               "wall_time_s": time.perf_counter() - t_start, "compute_s": sim.compute_seconds,
               "h5": str(out), "xdmf": str(out.with_suffix(".xdmf"))}
    with ResultWriter(out, {"kind": "settle", "spec": spec, "seed": seed, "threads": threads}) as w:
        for t, step, arrays, wall, ke in frames_mem:
            w.add_snapshot(t, step, arrays)
            w.append_series("walls", {"time_s": t, "force_N": wall[:, :3], "torque_Nm": wall[:, 3:]})
            w.append_series("energy", {"time_s": t, "kinetic_energy_J": ke})
        w.set_group("summary", {k: v for k, v in summary.items() if isinstance(v, (int, float))})
    return summary


def _ensure_particles(sim, state):
    """Give a freshly built simulation the particle count of a checkpoint."""
    # restore_state replaces every per-particle array, so nothing to insert here
