"""Run control shared by the virtual experiments (Xia et al. 2025, Agronomy 15:971).

* :func:`scaled_parameters` — the parameter set with the coarse-graining rule of
  :mod:`dem.experiments.fidelity` applied (JKR surface energy x s);
* :class:`Collector` — snapshots and time series kept in memory, saved with every checkpoint
  so a resumed run loses nothing, then written to one :class:`dem.io.ResultWriter`;
* :func:`run_stage` — run a simulation in output intervals with progress, a stop request,
  a rest criterion on the kinetic energy and periodic checkpoints.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np

from ..io import read_checkpoint, write_checkpoint
from ..parameter_sets import load_parameters
from ..stopping import Stopped  # the library's one stop signal, re-exported

__all__ = ["Stopped", "scaled_parameters", "Collector", "run_stage", "rms_speed", "particle_count",
           "cache_key", "default_cache_dir", "to_jsonable"]


def scaled_parameters(params, size_scale: float, cohesion_scaling: str = "linear"):
    """(original ParameterSet, ParameterSet to simulate) for coarse-graining factor s.

    The ranges of a parameter set (:data:`dem.parameter_sets.FACTOR_INFO`, ``EXTRA_KEYS``) are
    the material's: they are checked on the original set only.  The set to simulate is the
    coarse-grained model of that material (G x s, a cohesive wall's surface energy x s, an EEPA
    pull-off force x s^2), so it is not held to them again: a G of 30 J/m2 is 75 J/m2 at s = 2.5
    and runs; what the contact law can run is checked where its pairs are built
    (:class:`dem.materials.Interaction`, e.g. a surface energy up to 1000 J/m2)."""
    ps = load_parameters(params).require_supported()
    if cohesion_scaling not in ("linear", "none"):
        raise ValueError(f"cohesion_scaling = {cohesion_scaling!r}; allowed: linear, none")
    if size_scale == 1.0 or cohesion_scaling == "none":
        return ps, ps
    s = float(size_scale)
    factors = {**ps.factors, "G": ps.factors["G"] * s}
    extras = dict(ps.extras)
    description = f"surface energy x {size_scale:g} for coarse-graining"
    for key in ("wall_surface_energy_J_m2", "table_surface_energy_J_m2"):  # the same rule for a cohesive wall
        if extras.get(key) is not None:
            extras[key] = extras[key] * s
    if extras.get("eepa_pull_off_force_N") is not None:
        # a force: scales as s^2 like the JKR pull-off 3 pi gamma R* with gamma x s, R* x s
        extras["eepa_pull_off_force_N"] = extras["eepa_pull_off_force_N"] * s ** 2
        description += f", EEPA pull-off force x {size_scale ** 2:g}"
    return ps, dataclasses.replace(ps, factors=factors, extras=extras, defaulted_factors=(),
                                   source=f"{ps.source}; {description}")


def rms_speed(sim) -> float:
    """sqrt(2 KE / M): the rest criterion's speed [m/s] (rotation included in KE)."""
    a = sim.a
    free = a["clump"] < 0
    m = float(a["mass"][free].sum() + a["body_mass"].sum())
    return math.sqrt(2.0 * sim.kinetic_energy() / m) if m > 0 else 0.0


def translational_rms_speed(sim) -> float:
    """sqrt(2 KE_t / M) with the translational kinetic energy only [m/s]: the rest criterion of
    a bed, whose shape is at rest even while a rattler spins in place (a sphere held by a single
    adhesive contact under about zero load has no friction to stop its spin)."""
    a = sim.a
    free = a["clump"] < 0
    m = float(a["mass"][free].sum() + a["body_mass"].sum())
    if m <= 0:
        return 0.0
    ke = np.sum(a["mass"][free] * np.sum(a["vel"][free] ** 2, axis=1))
    ke += np.sum(a["body_mass"] * np.sum(a["body_vel"] ** 2, axis=1))
    return math.sqrt(float(ke) / m)


def particle_count(sim) -> int:
    """Particles as the paper counts them: free spheres plus clumps."""
    return int((sim.a["clump"] < 0).sum()) + sim.n_clumps


def to_jsonable(v):
    if hasattr(v, "__dataclass_fields__"):
        v = dataclasses.asdict(v)
    if isinstance(v, dict):
        return {str(k): to_jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [to_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return to_jsonable(v.tolist())
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, bytes):              # HDF5 string attributes and datasets
        return v.decode("utf-8", "replace")
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def cache_key(*parts) -> str:
    text = json.dumps(to_jsonable(list(parts)), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def default_cache_dir() -> Path:
    """``$DIBBLE_CACHE_DIR`` or ``~/.cache/dibble``."""
    return Path(os.environ.get("DIBBLE_CACHE_DIR") or Path.home() / ".cache" / "dibble")


class Collector:
    """Snapshots (a few) and series rows (many) of a run, checkpointable."""

    def __init__(self):
        self.snapshots: list[tuple[float, int, str, dict]] = []
        self.series: dict[str, list[dict]] = {}

    def snapshot(self, sim, label: str):
        self.snapshots.append((sim.time, sim.step, label, sim.snapshot()))

    def row(self, name: str, **values):
        self.series.setdefault(name, []).append({k: np.array(v, dtype=float) for k, v in values.items()})

    def column(self, name: str, col: str) -> np.ndarray:
        return np.array([r[col] for r in self.series.get(name, [])])

    # ------------------------------------------------------------ checkpoint
    def to_state(self) -> tuple[dict, dict]:
        state, scalars = {}, {"n_snapshots": len(self.snapshots),
                              "series_names": json.dumps(sorted(self.series))}
        for k, (t, step, label, arrays) in enumerate(self.snapshots):
            scalars[f"snap_{k}"] = json.dumps([t, step, label])
            for name, a in arrays.items():
                state[f"rec/snap{k}/{name}"] = a
        for name, rows in self.series.items():
            for col in rows[0]:
                state[f"rec/series/{name}/{col}"] = np.array([r[col] for r in rows])
        return state, scalars

    def load_state(self, state: dict, scalars: dict):
        self.snapshots = []
        for k in range(int(scalars["n_snapshots"])):
            t, step, label = json.loads(scalars[f"snap_{k}"])
            pre = f"rec/snap{k}/"
            arrays = {key[len(pre):]: v for key, v in state.items() if key.startswith(pre)}
            self.snapshots.append((t, step, label, arrays))
        self.series = {}
        for name in json.loads(scalars["series_names"]):
            pre = f"rec/series/{name}/"
            cols = {key[len(pre):]: v for key, v in state.items() if key.startswith(pre)}
            n = len(next(iter(cols.values())))
            self.series[name] = [{c: v[i] for c, v in cols.items()} for i in range(n)]

    def write(self, writer):
        labels = []
        for t, step, label, arrays in self.snapshots:
            writer.add_snapshot(t, step, arrays)
            labels.append(label)
        for name, rows in self.series.items():
            for r in rows:
                writer.append_series(name, r)
        writer.set_group("snapshot_labels", {"labels": np.array(labels, dtype=object).astype(str)})


def save_checkpoint(path, sim, collector: Collector, stage: str, extra: dict | None = None):
    state, scalars = sim.checkpoint_state()
    cs, csc = collector.to_state()
    state = {**{f"sim/{k}": v for k, v in state.items()}, **cs}
    scalars = {**{f"sim_{k}": v for k, v in scalars.items()}, **csc, "stage": stage,
               "extra": json.dumps(to_jsonable(extra or {}))}
    write_checkpoint(path, state, scalars)


def load_checkpoint(path, sim, collector: Collector) -> tuple[str, dict]:
    """Restore ``sim`` (built the same way) and ``collector``; returns (stage, extra)."""
    state, scalars = read_checkpoint(path)
    sim_state = {k[4:]: v for k, v in state.items() if k.startswith("sim/")}
    sim_scalars = {k[4:]: v for k, v in scalars.items() if k.startswith("sim_")}
    _ensure_size(sim, sim_state)
    sim.restore_state(sim_state, sim_scalars)
    collector.load_state(state, scalars)
    return str(scalars["stage"]), json.loads(scalars["extra"])


def _ensure_size(sim, state):
    """restore_state replaces every particle array; nothing to pre-insert."""


def run_stage(sim, duration_s: float, output_every: int, on_output=None, *, progress=None,
              stage: str = "simulate", frac0: float = 0.0, frac1: float = 1.0, should_stop=None,
              rest_speed: float | None = None, rest_after_s: float | None = None,
              rest_checks: int = 2, checkpoint=None, checkpoint_every_s: float = 60.0,
              speed_fn=None) -> dict:
    """Run up to ``duration_s`` more seconds; stop early at rest or on request.

    At rest: ``sim.time >= rest_after_s`` and the rms speed below ``rest_speed`` at
    ``rest_checks`` consecutive outputs (speed from ``speed_fn(sim)``, default
    :func:`rms_speed`).  ``checkpoint()`` is called every
    ``checkpoint_every_s`` seconds of wall time.  Raises :class:`Stopped` on a stop request.
    Returns {"at_rest", "rms_speed_m_s", "stopped"}."""
    import time as _t
    t_end = sim.time + duration_s
    total = max(duration_s, 1e-12)
    t_start = sim.time
    state = {"low": 0, "at_rest": False, "stopped": False, "last_ck": _t.monotonic(), "v": math.nan}

    def out(s):
        if on_output is not None:
            on_output(s)
        if rest_speed is not None:
            v = (speed_fn or rms_speed)(s)
            state["v"] = v
            if (rest_after_s is None or s.time >= rest_after_s) and v < rest_speed:
                state["low"] += 1
            else:
                state["low"] = 0
            state["at_rest"] = state["low"] >= rest_checks
        if progress is not None:
            progress(frac0 + (frac1 - frac0) * min(1.0, (s.time - t_start) / total), stage)
        if checkpoint is not None and _t.monotonic() - state["last_ck"] > checkpoint_every_s:
            checkpoint()
            state["last_ck"] = _t.monotonic()

    def stop(s):
        if should_stop is not None and should_stop():
            state["stopped"] = True
            return True
        return state["at_rest"]

    steps = int(math.ceil((t_end - sim.time) / sim.dt - 1e-9))
    if steps > 0:
        sim.run(steps=steps, output_every=output_every, on_output=out, stop_when=stop)
    if state["stopped"]:
        if checkpoint is not None:
            checkpoint()
        raise Stopped(f"{stage}: stopped on request at t = {sim.time:.4f} s")
    return {"at_rest": state["at_rest"], "rms_speed_m_s": state["v"]}
