"""Writes a running simulation to a result file: snapshots, wall forces, KE."""
from __future__ import annotations

import numpy as np


class Recorder:
    """``on_output`` callback for :meth:`Simulation.run`.

    Every call appends one row to the series ``walls`` (force and torque on
    every wall) and ``energy``; every ``snapshot_every``-th call also stores a
    particle snapshot.  ``progress(fraction, stage)`` is forwarded if given."""

    def __init__(self, writer, snapshot_every: int = 1, wall_names=None, progress=None, total_steps=None,
                 stage: str = "simulate", should_stop=None):
        self.writer = writer
        self.snapshot_every = max(1, int(snapshot_every))
        self.wall_names = wall_names
        self.progress = progress
        self.total_steps = total_steps
        self.stage = stage
        self.should_stop = should_stop
        self.calls = 0

    def __call__(self, sim):
        if self.calls % self.snapshot_every == 0:
            self.snapshot(sim)
        self.calls += 1
        row = {"time_s": sim.time, "step": sim.step}
        if sim.wall_force.shape[0]:
            row["force_N"] = sim.wall_force[:, :3].copy()
            row["torque_Nm"] = sim.wall_force[:, 3:].copy()
            row["offset_m"] = sim._wall_arrays["wall_off"].copy()
            self.writer.append_series("walls", row)
        self.writer.append_series("energy", {"time_s": sim.time, "kinetic_energy_J": sim.kinetic_energy(),
                                             "particles": sim.n})
        if self.progress is not None and self.total_steps:
            self.progress(min(1.0, sim.step / self.total_steps), self.stage)

    def snapshot(self, sim):
        self.writer.add_snapshot(sim.time, sim.step, sim.snapshot())

    def stop_requested(self, sim=None) -> bool:
        return bool(self.should_stop and self.should_stop())
