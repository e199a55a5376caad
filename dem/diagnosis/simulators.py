"""Pressing simulators injected into the diagnosis: ``simulate(condition, params, effect,
effect_params, seed) -> profile dict``.

* :class:`SurrogateSimulator` — the reduced-order model of :mod:`dem.diagnosis.surrogate`
  (fast; every profile is labelled ``simulator = "surrogate"``).
* :class:`DemSimulator` — the DEM pressing experiment (:func:`dem.experiments.pressing.run_press`),
  imported lazily.  Every run gets the effect's :class:`SimulationOptions` as
  ``simulation_options=``: per-template materials, tray walls and clumped peat are built into
  the simulation (:mod:`dem.experiments.options`), the EEPA contact law runs on the particle
  pairs and bonds are formed in the settled bed; EPSD rolling travels in the parameter set.
  Options the kernel cannot run (:func:`dem.experiments.options.unsupported_by_engine`, empty for
  the seven effects today) raise :class:`SimulatorUnavailable` naming what is missing, before
  anything runs.  Nothing else is simulated in their place.
* :class:`CachedSimulator` — memoises any simulator by (condition, parameters, effect, values,
  seed) and counts the runs; with a ``store`` folder every result is also kept on disk (one
  JSON file per run, written atomically), so a diagnosis or validation that is killed and
  started again with the same store reuses every run it had finished.  A run the DEM stops
  with a fault (an exploding overlap: the contact law outside its range, e.g. a very soft peat
  under the head) raises :class:`RunFault`; the store keeps the fault, so the same inputs are
  not simulated again, and the diagnosis leaves such values out of the candidate's range.

* :class:`SpeedPooledSimulator` — simulates every condition at one press speed and hands the
  profile to all speeds of that depth (a third of the DEM runs on the paper's 3 x 3 grid).  Only
  where speed does not move the hole: the paper's ANOVA gives p = 0.53 for speed, and here 10x
  instead of 20x press speed-up moved Z_S by +0.15 +- 0.25 mm (docs/convergence.md).  Results
  say so (``pooled_speed_mm_s``).

* :class:`BedAveragedSimulator` — every profile the mean of ``beds`` presses on beds rained with
  seeds ``seed, seed + 1, ...``: each grid value of a candidate otherwise rains one bed of its
  own, and at ``standard`` six beds of the same model scatter by sd 0.26 mm in mean depth at 5 mm
  (docs/diagnosis.md), as much as a weak effect.  Averaging K beds divides that by about sqrt(K)
  at K times the runs.  The profile says how many beds it averages and how far they scatter
  (``beds``, ``bed_seeds``, ``bed_sd_mean_depth_mm``, ``bed_sd_centre_depth_mm``).

A profile dict has ``sample_x_mm``, ``sample_depth_mm``, ``mean_depth_mm``, ``centre_depth_mm``,
``end_depth_mm`` and optionally ``loaded_sample_depth_mm``.
"""
from __future__ import annotations

import hashlib
import inspect
import json
import tempfile
from pathlib import Path

import numpy as np

from ..atomic import write_text
from ..parameter_sets import load_parameters
from . import surrogate
from .data import Condition
from .effects import get_effect
from ..experiments.options import unsupported_by_engine

__all__ = ["SimulatorUnavailable", "RunFault", "SurrogateSimulator", "DemSimulator", "CachedSimulator",
           "SpeedPooledSimulator", "BedAveragedSimulator", "wrap_simulator", "make_simulator", "remeasure_store", "dem_profile", "SIMULATORS", "MAX_BEDS"]

SIMULATORS = ("dem", "surrogate")


class SimulatorUnavailable(RuntimeError):
    """The requested simulator cannot run this effect (or at all) in this installation."""


def _cond(condition) -> Condition:
    if isinstance(condition, Condition):
        return condition
    if isinstance(condition, dict):
        return Condition(float(condition["depth_mm"]), float(condition["speed_mm_s"]))
    d, v = condition
    return Condition(float(d), float(v))


class RunFault(RuntimeError):
    """The simulator ran the inputs and stopped with a fault (the DEM's SimulationError):
    deterministic for the same inputs, so it is stored like a result."""


class SurrogateSimulator:
    """The documented reduced-order hole model (a SURROGATE, never a DEM result)."""

    name = "surrogate"

    def __init__(self, fidelity: str = "standard"):
        self.fidelity = fidelity

    def options(self, params, effect, effect_params):
        return get_effect(effect).apply(params, effect_params)

    def __call__(self, condition, params, effect="none", effect_params=None, seed=0) -> dict:
        c = _cond(condition)
        return surrogate.simulate_profile(c.depth_mm, c.speed_mm_s, self.options(params, effect, effect_params),
                                          seed)

    def repose_angle_deg(self, params, effect="none", effect_params=None, seed=0) -> float:
        return surrogate.repose_angle_deg(self.options(params, effect, effect_params))


class DemSimulator:
    """The DEM pressing run at a fidelity preset (module docstring)."""

    name = "dem"

    def __init__(self, fidelity: str = "standard", work_dir=None, cache_dir=None, threads: int = 1,
                 progress=None, should_stop=None):
        self.fidelity = fidelity
        self.work_dir = Path(work_dir or tempfile.mkdtemp(prefix="dibble_diag_"))
        self.cache_dir = cache_dir
        self.threads = threads
        self.progress, self.should_stop = progress, should_stop
        self._n = 0

    @property
    def model_version(self) -> str:
        """The pressing bed's recipe and the hole measurement's version: stored results of another
        recipe or measurement are not reused (:func:`remeasure_store` carries them over)."""
        return self._pressing().RESULT_VERSION

    @staticmethod
    def _pressing():
        try:
            from ..experiments import pressing
        except ImportError as exc:
            raise SimulatorUnavailable(
                f"the DEM pressing experiment (dem.experiments.pressing) cannot be imported ({exc}); "
                f"use --simulator surrogate to run the diagnosis on the reduced-order model") from None
        if not hasattr(pressing, "run_press"):
            raise SimulatorUnavailable("dem.experiments.pressing has no run_press yet; "
                                       "use --simulator surrogate")
        return pressing

    def check(self, effect, params="xia2025"):
        """Raise SimulatorUnavailable if this effect cannot be run on the DEM here."""
        pressing = self._pressing()
        eff = get_effect(effect)
        opts = eff.apply(params, eff.strength_to_parameters(1.0) if eff.n_parameters else {})
        needs = opts.requires()
        if not needs:
            return
        missing = unsupported_by_engine(opts)
        if missing:
            raise SimulatorUnavailable(
                f"effect {effect} needs {', '.join(missing)} in the DEM kernel, which is not wired yet; "
                f"refusing to simulate a substitute")
        if "simulation_options" not in inspect.signature(pressing.run_press).parameters:
            raise SimulatorUnavailable(
                f"effect {effect} needs simulator options {', '.join(needs)}, but "
                f"dem.experiments.pressing.run_press does not accept simulation_options= yet")

    def check_conditions(self, conditions) -> None:
        """Raise ValueError, before anything runs, if a condition is outside what this fidelity's
        cell allows (e.g. ``quick`` presses at most 5 mm deep)."""
        from ..experiments.fidelity import get_fidelity
        pressing = self._pressing()
        fid = get_fidelity(self.fidelity)
        for c in conditions:
            c = _cond(c)
            pressing.validate_press_input(c.depth_mm, c.speed_mm_s, fid)

    def __call__(self, condition, params, effect="none", effect_params=None, seed=0) -> dict:
        c = _cond(condition)
        pressing = self._pressing()
        self.check(effect, params)
        opts = get_effect(effect).apply(params, effect_params)
        missing = unsupported_by_engine(opts)
        if missing:      # check() saw the strongest prior value; these values may need more
            raise SimulatorUnavailable(f"effect {effect} needs {', '.join(missing)} in the DEM kernel, which is "
                                       f"not wired yet; refusing to simulate a substitute")
        kwargs = {"simulation_options": opts}
        self._n += 1
        # the file name follows from the run's inputs, so a resumed diagnosis finds the same name
        tag = _digest([self.fidelity, load_parameters(params).to_dict(), effect,
                       sorted((effect_params or {}).items()), c.depth_mm, c.speed_mm_s, int(seed)])[:10]
        out = self.work_dir / f"press_{effect}_d{c.depth_mm:g}_v{c.speed_mm_s:g}_s{int(seed)}_{tag}.h5"
        from ..engine.simulation import SimulationError
        try:
            r = pressing.run_press(c.depth_mm, c.speed_mm_s, load_parameters(opts.parameters), self.fidelity,
                                   int(seed), out, should_stop=self.should_stop, cache_dir=self.cache_dir,
                                   threads=self.threads, **kwargs)
        except SimulationError as exc:
            raise RunFault(f"DEM press {effect} {sorted((effect_params or {}).items())} at "
                           f"{c.depth_mm:g} mm, {c.speed_mm_s:g} mm/s, seed {int(seed)}: {exc}") from None
        return dem_profile(r, self.fidelity, c, out, seed)


def dem_profile(r: dict, fidelity, condition, h5, seed) -> dict:
    """The profile dict of a DEM press from its summary (``run_press`` or ``measure_press_file``)."""
    c = _cond(condition)
    z = [float(v) for v in r["sample_depth_mm"]]
    prof = {"simulator": "dem", "fidelity": fidelity, "depth_mm": c.depth_mm,
            "speed_mm_s": c.speed_mm_s, "sample_x_mm": [float(v) for v in r["sample_x_mm"]],
            "sample_depth_mm": z, "mean_depth_mm": float(r["mean_depth_mm"]),
            "centre_depth_mm": float(r.get("centre_depth_mm", z[len(z) // 2])),
            "end_depth_mm": 0.5 * (z[0] + z[-1]), "h5": str(h5), "seed": int(seed)}
    if r.get("probe_radius_mm") is not None:
        prof["probe_radius_mm"] = float(r["probe_radius_mm"])
    return prof


def remeasure_store(store, progress=None) -> dict:
    """Carry the stored DEM presses of ``store`` over to the current hole measurement.

    A record of the current bed recipe but another measurement is measured again from its HDF5
    file (:func:`dem.experiments.pressing.measure_press_file`, no simulation) and stored under the
    current key beside the old record; a stored fault is carried over as it is (it happened
    before any measurement).  Records of another bed recipe, and those whose HDF5 file is gone,
    are left alone and counted.  Returns the counts."""
    from ..experiments import pressing
    store = Path(store)
    if not store.is_dir():
        raise ValueError(f"store = {str(store)!r} is not a folder of stored runs")
    current = pressing.RESULT_VERSION
    counts = {"remeasured": 0, "faults_carried": 0, "current": 0, "other_recipe": 0, "missing_h5": 0}
    files = sorted(store.glob("*.json"))
    for i, path in enumerate(files):
        try:
            record = json.loads(path.read_text())
            key = json.loads(record["key"])
        except (OSError, ValueError, KeyError):
            continue
        version = str(key.get("model_version", ""))
        if key.get("simulator") != "dem":
            continue
        if version == current:
            counts["current"] += 1
            continue
        if version.split("/")[0] != pressing.BED_VERSION:
            counts["other_recipe"] += 1
            continue
        key["model_version"] = current
        text = json.dumps(key, sort_keys=True)
        target = store / f"{_digest(text)[:24]}.json"
        if target.exists():
            continue
        if "fault" in record:
            new = {"key": text, "fault": record["fault"]}
            counts["faults_carried"] += 1
        else:
            h5 = record["result"].get("h5")
            if not h5 or not Path(h5).exists():
                counts["missing_h5"] += 1
                continue
            r = pressing.measure_press_file(h5, png=Path(h5).with_suffix(".remeasured.png"))
            c = Condition(float(key["depth_mm"]), float(key["speed_mm_s"]))
            new = {"key": text, "result": dem_profile(r, key.get("fidelity"), c, h5, key["seed"])}
            counts["remeasured"] += 1
        _write_record(target, new)
        if progress:
            progress((i + 1) / len(files), f"remeasured {counts['remeasured']}")
    return counts


def _write_record(path: Path, record: dict) -> None:
    """Write a stored run's JSON atomically: a killed run never leaves a half-written record."""
    write_text(path, json.dumps(record), mode=0o600)  # 0600, as tempfile.mkstemp made it


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


class CachedSimulator:
    """Memoise a simulator; ``runs`` counts the underlying calls, ``reused`` the results read
    back from ``store`` (a folder; None keeps them in memory only)."""

    def __init__(self, inner, store=None):
        self.inner = inner
        self.name = getattr(inner, "name", "custom")
        self.fidelity = getattr(inner, "fidelity", None)
        self.cache: dict = {}
        self.runs = 0
        self.reused = 0
        self.store = Path(store) if store is not None else None

    @staticmethod
    def _key(c, params, effect, effect_params, seed):
        p = json.dumps(load_parameters(params).to_dict(), sort_keys=True)
        e = json.dumps({k: round(float(v), 12) for k, v in sorted((effect_params or {}).items())})
        return (c, p, effect, e, int(seed))

    def _stored_key(self, key) -> str:
        """The record's key: the run's inputs and, where the simulator has one, its
        ``model_version`` (a result of another bed recipe is never reused)."""
        c, p, effect, e, seed = key
        record = {"simulator": self.name, "fidelity": self.fidelity, "depth_mm": c.depth_mm,
                  "speed_mm_s": c.speed_mm_s, "params": json.loads(p), "effect": effect,
                  "effect_params": json.loads(e), "seed": seed}
        version = getattr(self.inner, "model_version", None)
        if version is not None:
            record["model_version"] = version
        return json.dumps(record, sort_keys=True)

    def _load(self, key):
        if self.store is None:
            return None
        text = self._stored_key(key)
        path = self.store / f"{_digest(text)[:24]}.json"
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError):
            return None
        if record.get("key") != text:
            return None
        if "fault" in record:
            return RunFault(record["fault"])
        return record["result"]

    def _save(self, key, result) -> None:
        if self.store is None:
            return
        self.store.mkdir(parents=True, exist_ok=True)
        text = self._stored_key(key)
        path = self.store / f"{_digest(text)[:24]}.json"
        record = {"key": text, "fault": str(result)} if isinstance(result, RunFault) else {"key": text, "result": result}
        _write_record(path, record)

    def __call__(self, condition, params, effect="none", effect_params=None, seed=0) -> dict:
        c = _cond(condition)
        key = self._key(c, params, effect, effect_params, seed)
        if key not in self.cache:
            stored = self._load(key)
            if stored is not None:
                self.cache[key] = stored
                self.reused += 1
            else:
                try:
                    self.cache[key] = self.inner(c, params, effect, effect_params, seed)
                except RunFault as fault:
                    self.cache[key] = fault
                self.runs += 1
                self._save(key, self.cache[key])
        if isinstance(self.cache[key], RunFault):
            raise RunFault(str(self.cache[key]))
        return self.cache[key]

    def __getattr__(self, item):
        if item in ("repose_angle_deg", "check", "check_conditions"):
            return getattr(self.inner, item)
        raise AttributeError(item)


class SpeedPooledSimulator:
    """Every condition run at ``speed_mm_s`` (module docstring); wrap a :class:`CachedSimulator`
    so that the speeds of one depth share one run."""

    def __init__(self, inner, speed_mm_s: float):
        if not (isinstance(speed_mm_s, (int, float)) and 0 < speed_mm_s <= 100):
            raise ValueError(f"pool_speeds = {speed_mm_s!r} is outside the allowed range (0, 100] mm/s")
        self.inner = inner
        self.pooled_speed_mm_s = float(speed_mm_s)
        self.name = getattr(inner, "name", "custom")
        self.fidelity = getattr(inner, "fidelity", None)

    def __call__(self, condition, params, effect="none", effect_params=None, seed=0) -> dict:
        c = _cond(condition)
        prof = dict(self.inner(Condition(c.depth_mm, self.pooled_speed_mm_s), params, effect, effect_params, seed))
        prof["speed_mm_s"] = c.speed_mm_s
        prof["simulated_speed_mm_s"] = self.pooled_speed_mm_s
        return prof

    def check_conditions(self, conditions) -> None:
        self.inner.check_conditions([(_cond(c).depth_mm, self.pooled_speed_mm_s) for c in conditions])

    def __getattr__(self, item):
        if item in ("repose_angle_deg", "check", "runs", "reused", "store"):
            return getattr(self.inner, item)
        raise AttributeError(item)


MAX_BEDS = 16


class BedAveragedSimulator:
    """Each profile averaged over ``beds`` bed seeds (module docstring); wrap a
    :class:`CachedSimulator` (or a :class:`SpeedPooledSimulator` around one) so that every bed's
    run is kept on its own and a larger ``beds`` reuses the smaller one's runs."""

    AVERAGED = ("sample_depth_mm", "loaded_sample_depth_mm")

    def __init__(self, inner, beds: int):
        if isinstance(beds, bool) or not isinstance(beds, int) or not 1 <= beds <= MAX_BEDS:
            raise ValueError(f"beds = {beds!r} is outside the allowed range: an integer 1 to {MAX_BEDS}")
        self.inner = inner
        self.beds = beds
        self.name = getattr(inner, "name", "custom")
        self.fidelity = getattr(inner, "fidelity", None)

    def __call__(self, condition, params, effect="none", effect_params=None, seed=0) -> dict:
        seeds = [int(seed) + j for j in range(self.beds)]
        profs = [self.inner(condition, params, effect, effect_params, s) for s in seeds]
        if self.beds == 1:
            return profs[0]
        x0 = np.asarray(profs[0]["sample_x_mm"], float)
        for p, s in zip(profs[1:], seeds[1:]):
            if np.asarray(p["sample_x_mm"], float).shape != x0.shape or \
                    not np.allclose(p["sample_x_mm"], x0, atol=1e-9):
                raise ValueError(f"bed seed {s} samples the hole at other positions than bed seed {seeds[0]}; "
                                 f"profiles of different sampling cannot be averaged")
        out = dict(profs[0])
        for key in self.AVERAGED:
            if all(key in p for p in profs):
                out[key] = [float(v) for v in np.mean([np.asarray(p[key], float) for p in profs], axis=0)]
            else:
                out.pop(key, None)
        z = np.asarray(out["sample_depth_mm"], float)
        mean_d = np.array([p["mean_depth_mm"] for p in profs], float)
        centre = np.array([p["centre_depth_mm"] for p in profs], float)
        out.update(mean_depth_mm=float(mean_d.mean()), centre_depth_mm=float(centre.mean()),
                   end_depth_mm=float(0.5 * (z[0] + z[-1])), seed=seeds[0], beds=self.beds, bed_seeds=seeds,
                   bed_sd_mean_depth_mm=float(mean_d.std(ddof=1)), bed_sd_centre_depth_mm=float(centre.std(ddof=1)))
        out.pop("h5", None)
        out["h5_files"] = [p["h5"] for p in profs if "h5" in p]
        return out

    def check_conditions(self, conditions) -> None:
        self.inner.check_conditions(conditions)

    def __getattr__(self, item):
        if item in ("repose_angle_deg", "check", "runs", "reused", "store", "pooled_speed_mm_s", "model_version"):
            return getattr(self.inner, item)
        raise AttributeError(item)


def wrap_simulator(sim, pool_speeds_mm_s=None, beds: int = 1):
    """``sim`` (a :class:`CachedSimulator`) pooled over speeds and averaged over beds as asked:
    the one composition the command line and the service job both use."""
    if pool_speeds_mm_s is not None:
        sim = SpeedPooledSimulator(sim, pool_speeds_mm_s)
    return sim if beds == 1 else BedAveragedSimulator(sim, beds)


def make_simulator(name: str, fidelity: str = "standard", **kw):
    """``"surrogate"`` or ``"dem"`` (the DEM one is checked when it first runs)."""
    if name == "surrogate":
        return SurrogateSimulator(fidelity)
    if name == "dem":
        return DemSimulator(fidelity, **kw)
    raise ValueError(f"simulator = {name!r} is unknown; allowed: {', '.join(SIMULATORS)}")
