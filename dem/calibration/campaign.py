"""The calibration campaign: PB -> steepest ascent -> BBD -> surrogate -> GA -> verification.

One campaign is one HDF5 file holding the configuration, every stage's design, every
run's spec, seed and result, every fitted model's metrics and the final answer.

Resuming: re-running a campaign on its file reuses the stored designs and results, so a
finished run is never recomputed; runs that failed are retried. A run repeats its seed, so a
run that failed ``max_attempts`` times in a row with the same error (default 2) has given up:
it is not retried (``retry_failed`` runs it again) and its stage stops, naming it, unless
``drop_failed`` lets the stage go on without it (the mean over each point's other replicates;
the dropped runs are listed in the stage's outputs). A dead worker process is the
machine's fault and a run stopped on request was interrupted: neither counts towards
giving up. Each finished run is written to the file as soon as it arrives, by
copy-on-write: the file is copied to a temporary name, updated, flushed to disk and
renamed over the original (an atomic replace), so a campaign killed at any moment leaves
the last complete file behind and loses no finished run. Campaign files are small (a few
kB per run), so the copy is cheap next to a DEM run.

Runs go through an executor: it takes run specs and yields one result dict per run as
runs complete (:mod:`dem.calibration.campaign_runs`).  The response is any picklable
callable ``response(factors: dict, seed: int) -> float``; two optional hooks: a response
with ``accepts_run_id = True`` is called with ``run_id=`` as well, and one with a
``for_campaign(path)`` method is replaced by what that returns (e.g. bound to a folder
beside the campaign file for its run files).

This module drives the campaign (:class:`Campaign`) and re-exports the names of its parts:

- :mod:`dem.calibration.campaign_config`: the configuration, the budget presets per
  fidelity, the runs expected per stage;
- :mod:`dem.calibration.campaign_stages`: the stages (their designs and steps, the run
  budget);
- :mod:`dem.calibration.campaign_runs`: responses, executors, each run's record and the
  retry and give-up rules;
- :mod:`dem.calibration.campaign_file`: the resumable campaign file (copy-on-write
  transactions, the lock);
- :mod:`dem.calibration.campaign_report`: the file read back as plain data
  (:func:`load_summary`).

The service runner of the ``calibration`` job kind lives in :mod:`worker.runners.calibration`.
"""
from __future__ import annotations

import json
import os
import time
import warnings
from typing import Callable, Mapping

import numpy as np

from .campaign_config import FIDELITY_PRESETS, CampaignConfig, config_for_fidelity, estimated_runs
from .campaign_file import (FORMAT_NAME, FORMAT_VERSION, CampaignStore, dumps, first_difference,
                            json_attr, utc_now)
from .campaign_report import load_summary, stage_order
from .campaign_runs import (CampaignRunError, Executor, InProcessExecutor, PoolExecutor, Response,
                            RunsGaveUp, SyntheticResponse, UndefinedResponse, check_failures,
                            execute_run, gave_up, record_result, stage_values)
from .campaign_stages import STAGE_KEYS, BudgetExceeded, CampaignStages, Stage
from .factors import FactorSpace

__all__ = [
    "Campaign", "ProgressCallback",
    # re-exported from the parts
    "CampaignConfig", "FIDELITY_PRESETS", "config_for_fidelity", "estimated_runs",
    "CampaignStore", "FORMAT_NAME", "FORMAT_VERSION", "dumps",
    "load_summary", "stage_order",
    "Response", "SyntheticResponse", "UndefinedResponse", "execute_run", "Executor",
    "InProcessExecutor", "PoolExecutor", "CampaignRunError", "RunsGaveUp",
    "Stage", "STAGE_KEYS", "BudgetExceeded",
]

ProgressCallback = Callable[[str, int, int, "float | None"], None]


# --------------------------------------------------------------------------- the campaign

class Campaign(CampaignStages):
    """Drives a calibration campaign stored in one HDF5 file.

    ``Campaign(path, config, response).run()`` starts a new campaign (the file must not
    exist) or, with ``resume=True``, continues the stored one (its stored configuration
    wins; a different ``config`` is an error). Returns the final answer as a dict.

    Failed runs (module docstring): ``max_attempts`` identical failures in a row give a run
    up; ``retry_failed`` retries given-up runs anyway; ``drop_failed`` lets a stage go on
    without its given-up runs (every PB row and verification point still needs one finished
    replicate; a Box-Behnken point may go altogether; a steepest-ascent level then has no
    mean). ``steepest_patience`` K > 0 ends the steepest-ascent path once K levels in a row
    after the one nearest the target moved farther away (:func:`path_moved_away`); the runs
    of the levels beyond are recorded as ``skipped`` and the stage's outputs name them. These
    are choices of how to run, not part of the stored configuration.
    """

    def __init__(self, path, config: CampaignConfig | None = None,
                 response: Response | None = None, executor: Executor | None = None,
                 progress: ProgressCallback | None = None, resume: bool = False,
                 max_attempts: int = 2, retry_failed: bool = False, drop_failed: bool = False,
                 steepest_patience: int = 0):
        if response is None:
            raise ValueError("a campaign needs a response(factors, seed) callable")
        if int(max_attempts) < 1:
            raise ValueError(f"max_attempts must be >= 1, got {max_attempts!r}")
        self.max_attempts = int(max_attempts)
        self.retry_failed = bool(retry_failed)
        self.drop_failed = bool(drop_failed)
        if int(steepest_patience) < 0:
            raise ValueError(f"steepest_patience must be >= 0 (0 = every level), got {steepest_patience!r}")
        self.steepest_patience = int(steepest_patience)
        #: per stage, the run ids left out of its means (drop_failed)
        self.dropped_runs: dict[str, list[str]] = {}
        self.store = CampaignStore(path)
        bind = getattr(response, "for_campaign", None)
        self.response = bind(self.store.path) if callable(bind) else response
        self.executor = executor if executor is not None else PoolExecutor()
        self.progress = progress or (lambda stage, done, total, eta_s: None)
        self.resume = resume
        if self.store.exists():
            if not resume:
                raise FileExistsError(
                    f"campaign file {self.store.path} exists; resume it or choose another --out")
            with self.store.read() as h5:
                if h5.attrs.get("format") != FORMAT_NAME:
                    raise ValueError(f"{self.store.path} is not a Dibble calibration campaign file")
                stored = CampaignConfig.from_json(h5.attrs["config"])
                stored_setup = json_attr(h5, "response_setup")
            if config is not None and config.to_json() != stored.to_json():
                raise ValueError(
                    f"campaign {self.store.path} was started with a different configuration; "
                    "resume it without changing settings")
            self.config = stored
            self._check_response_setup(stored_setup)
        else:
            if config is None:
                raise ValueError("a new campaign needs a configuration")
            config.validate()
            self.config = config
        self.space = self.config.space

    def _response_setup(self):
        """What the response runs (e.g. the repose preset's geometry and particle counts), or
        None where the response does not say (``setup()``)."""
        setup = getattr(self.response, "setup", None)
        return json.loads(dumps(setup())) if callable(setup) else None

    def _check_response_setup(self, stored) -> None:
        """A resumed campaign's response must run what its finished runs ran: a preset changed
        since (e.g. a new ``standard``) would mix two experiments in one design."""
        current = self._response_setup()
        if current is None:
            return
        if stored is None:
            # a file from before the setup was recorded: record it now, and say so
            warnings.warn(f"campaign {self.store.path} does not record its response's setup; "
                          "recording the present one, which its finished runs are assumed to share")
            with self.store.write() as h5:
                h5.attrs["response_setup"] = dumps(current)
            return
        if stored != current:
            changed = first_difference(stored, current)
            raise ValueError(
                f"campaign {self.store.path} was run with {changed[0]} = {changed[1]!r}, but the "
                f"response now runs {changed[0]} = {changed[2]!r} (the preset has changed since); "
                "its finished runs cannot be mixed with new ones: start a new campaign")

    # -- file helpers
    def _init_file(self) -> None:
        if self.store.exists():
            return
        setup = self._response_setup()
        with self.store.write() as h5:
            h5.attrs["format"] = FORMAT_NAME
            h5.attrs["format_version"] = FORMAT_VERSION
            h5.attrs["config"] = self.config.to_json()
            if setup is not None:
                h5.attrs["response_setup"] = dumps(setup)
            h5.attrs["created_utc"] = utc_now()
            h5.attrs["status"] = "running"
            h5.attrs["wall_time_s"] = 0.0
            h5.create_group("stages")

    def _stage_outputs(self, name: str):
        with self.store.read() as h5:
            group = h5.get(f"stages/{name}")
            if group is None or not group.attrs.get("complete", False):
                return None
            return json_attr(group, "outputs")

    def _load_stage(self, name: str) -> Stage | None:
        with self.store.read() as h5:
            group = h5.get(f"stages/{name}")
            if group is None or "design_coded" not in group:
                return None
            space = FactorSpace.from_list(json_attr(group, "factor_space"))
            dummy = group["dummy_coded"][()] if "dummy_coded" in group else None
            return Stage(name, group.attrs["kind"], space, group["design_coded"][()],
                          json_attr(group, "fixed", {}), int(group.attrs["replicates"]),
                          int(group.attrs["seed_key"]), dummy)

    def _save_stage(self, stage: Stage) -> None:
        with self.store.write() as h5:
            group = h5.require_group(f"stages/{stage.name}")
            group.attrs["kind"] = stage.kind
            group.attrs["factor_names"] = dumps(stage.space.names)
            group.attrs["factor_space"] = dumps(stage.space.to_list())
            group.attrs["fixed"] = dumps(stage.fixed)
            group.attrs["replicates"] = stage.replicates
            group.attrs["seed_key"] = stage.seed_key
            group.attrs["complete"] = False
            group.create_dataset("design_coded", data=stage.coded)
            group.create_dataset("design_real", data=stage.space.decode(stage.coded))
            if stage.dummy_coded is not None and stage.dummy_coded.size:
                group.create_dataset("dummy_coded", data=stage.dummy_coded)
            runs = group.create_group("runs")
            for spec in stage.specs(self.config.seed):
                run = runs.create_group(spec["run_id"].split(":", 1)[1])
                run.attrs["spec"] = dumps(spec)
                run.attrs["seed"] = spec["seed"]
                run.attrs["status"] = "pending"
                run.attrs["attempts"] = 0

    def _save_outputs(self, name: str, outputs: dict, arrays: Mapping[str, np.ndarray] | None = None,
                      kind: str | None = None) -> None:
        with self.store.write() as h5:
            group = h5.require_group(f"stages/{name}")
            if kind is not None:
                group.attrs["kind"] = kind
            for key, value in (arrays or {}).items():
                if key in group:
                    del group[key]
                group.create_dataset(key, data=np.asarray(value))
            group.attrs["outputs"] = dumps(outputs)
            group.attrs["complete"] = True
            group.attrs["completed_utc"] = utc_now()

    def _run_values(self, name: str) -> dict[str, dict]:
        with self.store.read() as h5:
            runs = h5[f"stages/{name}/runs"]
            return {key: {"status": runs[key].attrs["status"],
                          "value": float(runs[key].attrs.get("value", np.nan)),
                          "attempts": int(runs[key].attrs.get("attempts", 0)),
                          "error": str(runs[key].attrs.get("error", "")),
                          # identical failures in a row (files from before it was kept: 1)
                          "repeats": int(runs[key].attrs.get("repeats", 1)),
                          "spec": json_attr(runs[key], "spec")} for key in runs}

    def _count_runs(self) -> int:
        if not self.store.exists():
            return 0
        with self.store.read() as h5:
            return int(sum(len(h5[f"stages/{s}/runs"]) for s in h5["stages"]
                           if "runs" in h5[f"stages/{s}"]))

    # -- running
    def _execute(self, stage: Stage, allow_undefined: bool = False, whole_points: bool = False,
                 stop_when: Callable[[dict], bool] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Run the stage's pending runs; return the (n_runs, replicates) result matrix and
        the mask of the runs it keeps (False: dropped, see :func:`.campaign_runs.stage_values`).

        With ``allow_undefined``, runs whose response is undefined are final (NaN in the
        matrix, never re-run); otherwise they fail the stage like any error. Runs that gave
        up are not run again (unless ``retry_failed``); with ``drop_failed`` the stage goes
        on without them (NaN in the matrix, listed in ``self.dropped_runs[stage.name]``),
        as long as every point keeps a finished replicate or ``whole_points`` allows a
        point to go. ``stop_when(records)``, asked after each finished run, ends the stage
        early: the runs not finished by then are recorded as ``skipped`` (final, NaN)."""
        records = self._run_values(stage.name)
        finished = self._stage_outputs(stage.name)
        if finished is not None:  # its results are stored: nothing to run or decide again
            self.dropped_runs[stage.name] = list(finished.get("dropped_runs", []))
            return stage_values(stage, records)
        specs = [r["spec"] for r in sorted(records.values(), key=lambda r: r["spec"]["run_id"])]
        total = len(specs)
        final = ("done", "undefined", "skipped") if allow_undefined else ("done", "skipped")
        pending = [s for s in specs if records[s["run_id"].split(":", 1)[1]]["status"] not in final]
        given_up = [s["run_id"] for s in pending
                    if not self.retry_failed
                    and gave_up(records[s["run_id"].split(":", 1)[1]], self.max_attempts)]
        pending = [s for s in pending if s["run_id"] not in given_up]
        done = total - len(pending) - len(given_up)
        # a resumed stage may have enough levels already
        stopped = stop_when is not None and bool(pending) and stop_when(records)
        for spec in [] if stopped else pending:
            record = records[spec["run_id"].split(":", 1)[1]]
            if record["status"] in ("error", "undefined"):
                warnings.warn(
                    f"retrying {spec['run_id']} (attempt {record['attempts'] + 1}); it failed with: "
                    f"{record['error']}. A run repeats its seed, so it fails the same way unless the "
                    "code changed or the failure was the machine's (a killed worker)")
        self.progress(stage.name, done, total, 0.0 if not (pending or given_up) else None)
        errors = []
        started = time.perf_counter()
        finished_now = 0
        results = self.executor.run([] if stopped else pending, self.response)
        for result in results:
            key = result["run_id"].split(":", 1)[1]
            with self.store.write() as h5:
                run = h5[f"stages/{stage.name}/runs/{key}"]
                self._record_time(h5, finished_run=True)
                undefined = record_result(run, result, allow_undefined)
            if result["error"] is None or undefined:
                done += 1
            else:
                errors.append(f"{result['run_id']}: {result['error']}")
            finished_now += 1
            elapsed = time.perf_counter() - started
            remaining = total - done - len(errors) - len(given_up)
            eta = elapsed / finished_now * max(remaining, 0) if finished_now else None
            self.progress(stage.name, done, total, eta)
            if stop_when is not None and stop_when(self._run_values(stage.name)):
                stopped = True
                break
        if stopped:
            close = getattr(results, "close", None)
            if callable(close):
                close()  # a pool ends its running runs; they are not needed
            with self.store.write() as h5:
                for spec in pending:
                    run = h5[f"stages/{stage.name}/runs/{spec['run_id'].split(':', 1)[1]}"]
                    if run.attrs["status"] not in ("done", "undefined"):
                        run.attrs["status"] = "skipped"
                        run.attrs["skipped_utc"] = utc_now()
            done = total
            self.progress(stage.name, done, total, 0.0)
        values, kept, dropped = check_failures(stage, self._run_values(stage.name), errors,
                                               self.max_attempts, self.drop_failed, whole_points)
        self.dropped_runs[stage.name] = dropped
        if dropped:
            warnings.warn(f"stage {stage.name} goes on without {len(dropped)} run(s) that failed "
                          f"{self.max_attempts} times: {', '.join(dropped)}")
        return values, kept

    def _record_time(self, h5, finished_run: bool = False) -> None:
        """Bring ``wall_time_s`` and this session's entry of ``sessions`` (started, last
        update, wall seconds, runs finished, workers) up to date in the open file ``h5``."""
        session_s = time.perf_counter() - self._wall_started
        h5.attrs["wall_time_s"] = self._wall_base + session_s
        sessions = json_attr(h5, "sessions", [])
        entry = {"started_utc": self._session_started_utc, "updated_utc": utc_now(),
                 "wall_s": session_s,
                 "runs_finished": self._session_runs + int(finished_run),
                 "workers": getattr(self.executor, "max_workers", None)}
        self._session_runs = entry["runs_finished"]
        sessions = sessions[:self._session_index] + [entry]
        h5.attrs["sessions"] = dumps(sessions)

    def run(self) -> dict:
        """Run (or resume) every stage; return the final answer.

        The wall time of the file (``wall_time_s``) and this session's entry in
        ``sessions`` are brought up to date with every finished run and at the end, so a
        session killed mid-run loses at most the time since its last finished run."""
        with self.store.lock():
            self._wall_started = time.perf_counter()
            self._session_started_utc = utc_now()
            self._session_runs = 0
            self._init_file()
            with self.store.read() as h5:
                self._wall_base = float(h5.attrs.get("wall_time_s", 0.0))
                self._session_index = len(json_attr(h5, "sessions", []))
            try:
                final = self._run_stages()
            finally:
                with self.store.write() as h5:
                    self._record_time(h5)
                    h5.attrs["last_executor"] = dumps({
                        "type": type(self.executor).__name__,
                        "max_workers": getattr(self.executor, "max_workers", None),
                        "cpu_count": os.cpu_count()})
            self.store.compact()
            return final

    def _run_stages(self) -> dict:
        with self.store.read() as h5:
            if h5.attrs.get("status") == "complete" and "final" in h5.attrs:
                return json_attr(h5, "final")
        pb = self._pb()
        steep = self._steepest(pb)
        bbd = self._bbd(pb, steep)
        box = FactorSpace.from_list(bbd["box"])
        bbd_stage = self._load_stage("bbd")
        with self.store.read() as h5:
            bbd_values = h5["stages/bbd/response_mean"][()]
        X = bbd_stage.space.decode(bbd_stage.coded)
        y = np.asarray(bbd_values, dtype=float)
        X, y = X[np.isfinite(y)], y[np.isfinite(y)]  # points whose runs were all dropped
        verified = []
        round_index = 0
        while True:
            ga = self._optimise(round_index, pb["fixed"], box, X, y)
            check = self._verify(round_index, ga, box)
            if check is None:  # budget spent
                break
            verified.append(check)
            if check["within_tolerance"] or round_index >= int(self.config.max_refinements):
                break
            X = np.vstack([X, [[check["factors"][n] for n in box.names]]])
            y = np.append(y, check["measured_mean"])
            round_index += 1
        best = min(verified, key=lambda v: v["abs_error"])
        final = dict(best)
        final.update({"n_rounds": len(verified), "n_runs": self._count_runs(),
                      "selected_factors": pb["selected"], "fixed_factors": pb["fixed"]})
        with self.store.write() as h5:
            h5.attrs["final"] = dumps(final)
            h5.attrs["status"] = "complete"
            h5.attrs["completed_utc"] = utc_now()
        return final
