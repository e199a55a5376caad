"""The service runner of the ``calibration`` job kind (contract: :mod:`worker.tasks`).

``run_calibration_job(spec, job_dir, progress, should_stop, *, checkpoint_dir, executor,
threads)`` runs (or resumes) one calibration campaign:

- the campaign file is ``campaign.h5`` in ``checkpoint_dir`` (a folder that survives a
  worker crash; without one, the hidden ``job_dir/.campaign``), with every DEM run's
  result file in ``campaign.runs/`` beside it, so a re-queued job resumes without
  recomputing a finished run;
- the campaign's per-stage progress becomes one fraction over the whole campaign (the run
  count of stages not built yet is estimated from the configuration) and a stage text
  such as ``"bbd 12/27 runs, eta 340 s"``;
- ``should_stop()`` is polled whenever a run finishes (and, for an in-process executor,
  inside the running DEM run); the runner then raises :class:`worker.tasks.Cancelled`,
  with every finished run saved;
- the DEM runs fan out over ``executor`` (the service's pool or Dask cluster); without one
  (or with an inline executor) they run in this process, one after the other;
- a failed run is retried within the job until it finishes or has failed ``max_attempts``
  times with the same error (a run repeats its seed); then the job fails naming the run,
  or with ``drop_failed`` goes on without it (recorded as the stage's ``dropped_runs``);
- when the campaign is complete, ``job_dir`` receives, each written atomically:
  ``summary.json`` (the returned summary), ``campaign.h5`` (a copy of the campaign file),
  the plots of ``dibble report`` (``pb_pareto.png``, ``steepest_path.png``,
  ``surrogate_fit.png``, ``ga_convergence.png``, ``parameters.png``) and the DEM run files
  in ``job_dir/campaign.runs/``.

Spec fields (:class:`dem.specs.CalibrationSpec`, which the runner validates the spec with and
whose defaults it takes): ``target``, ``fidelity``, ``seed``, ``response`` (``aor`` or
``synthetic``, run as :data:`dem.calibration.commands.RESPONSES` names them), ``max_runs``,
``max_refinements``, ``max_attempts``, ``drop_failed``, ``steepest_patience``.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Callable

from dem import atomic
from dem.calibration.campaign import (FIDELITY_PRESETS, Campaign, CampaignConfig, CampaignRunError,
                                     InProcessExecutor, RunsGaveUp, estimated_runs, load_summary)
from dem.experiments.common import to_jsonable
from dem.specs import CalibrationSpec
from worker.executors import InlineExecutor
from worker.runners import cancellable
from worker.tasks import Cancelled

CAMPAIGN_FILE = "campaign.h5"
SUMMARY_FILE = "summary.json"
RUNS_FOLDER = "campaign.runs"

# Stages whose entries in the progress are runs (the others are model fits).
_RUN_STAGES = ("pb", "steepest", "bbd", "verify")


def job_config(spec: dict | CalibrationSpec, response_name: str) -> CampaignConfig:
    """The campaign configuration of a job spec.

    The budget preset is the spec's fidelity where the campaign has one (quick, standard),
    the standard preset otherwise (paper); the response runs at the spec's fidelity.
    """
    s = CalibrationSpec.model_validate(spec)
    settings = dict(FIDELITY_PRESETS.get(s.fidelity, FIDELITY_PRESETS["standard"]))
    for key in ("max_runs", "max_refinements"):
        if getattr(s, key) is not None:
            settings[key] = getattr(s, key)
    return CampaignConfig(target=s.target, seed=s.seed, fidelity=s.fidelity,
                          response_name=response_name, **settings)


class JobProgress:
    """Turns the campaign's ``(stage, done, total, eta_s)`` into ``progress(fraction, text)``
    and raises :class:`worker.tasks.Cancelled` once ``should_stop()`` is true."""

    def __init__(self, config: CampaignConfig, progress: Callable[[float, str], None],
                 should_stop: Callable[[], bool]):
        self.estimate = estimated_runs(config)
        self.report = progress
        self.should_stop = should_stop
        self.done: dict[str, int] = {}
        self.total: dict[str, int] = {}
        self.reported = 0.0

    def check(self) -> None:
        if self.should_stop():
            raise Cancelled()

    def fraction(self) -> float:
        total = sum(self.total.get(s, n) for s, n in self.estimate.items())
        total += sum(n for s, n in self.total.items() if s not in self.estimate)
        done = sum(self.done.values())
        # Never backwards: a stage larger than its estimate slows the bar instead.
        self.reported = max(self.reported, min(0.99, done / total) if total else 0.0)
        return self.reported

    def __call__(self, stage: str, done: int, total: int, eta_s: float | None) -> None:
        if stage.partition("-")[0] in _RUN_STAGES:
            self.done[stage], self.total[stage] = int(done), int(total)
            text = f"{stage} {done}/{total} runs"
        else:
            text = stage
        if eta_s is not None and done < total:
            text += f", eta {eta_s:.0f} s"
        self.report(self.fraction(), text)
        self.check()


def _in_process(executor) -> bool:
    return isinstance(executor, (InProcessExecutor, InlineExecutor))


def _publish_runs(src: Path, dst: Path) -> None:
    """Move the finished run files (not the hidden staging folders) into ``dst``."""
    if not src.is_dir():
        return
    dst.mkdir(parents=True, exist_ok=True)
    for item in sorted(src.iterdir(), key=lambda p: p.suffix == ".h5"):
        if item.is_file() and not item.name.startswith("."):
            os.replace(item, dst / item.name)


def _plots(summary: dict, job_dir: Path) -> list[str]:
    from dem.calibration.plots import write_campaign_plots

    staging = Path(tempfile.mkdtemp(prefix=".plots-", dir=job_dir))
    try:
        written = write_campaign_plots(summary, staging)
        names = []
        for path in written:
            os.replace(path, job_dir / path.name)
            names.append(path.name)
        return names
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def job_summary(final: dict, summary: dict, response_name: str, job_wall_s: float) -> dict:
    """The job's JSON summary from the campaign's final answer and its file summary."""
    failed = sum(int(s.get("runs_failed") or 0) for s in summary["stages"].values())
    return to_jsonable({
        "verified_angle_deg": final["measured_mean"],
        "verified_sd_deg": final.get("measured_sd"),
        "verified_runs_deg": final.get("measured"),
        "target_deg": final["target"],
        "abs_error_deg": final["abs_error"],
        "within_tolerance": final["within_tolerance"],
        "optimum_factors": final["factors"],
        "predicted_deg": final["predicted"],
        "prediction_spread_deg": final["prediction_spread"],
        "selected_factors": final.get("selected_factors"),
        "fixed_factors": final.get("fixed_factors"),
        "rounds": final.get("n_rounds"),
        "runs_done": summary["runs_done"],
        "runs_total": summary["runs_total"],
        "runs_failed": failed,
        "dropped_runs": sorted(r for s in summary["stages"].values()
                               for r in (s.get("outputs") or {}).get("dropped_runs", [])),
        "wall_time_s": summary["wall_time_s"],
        "job_wall_time_s": job_wall_s,
        "response": response_name,
        "fidelity": summary["config"]["fidelity"],
    })


@cancellable
def run_calibration_job(spec: dict | CalibrationSpec, job_dir, progress, should_stop, *,
                        checkpoint_dir=None, executor=None, threads: int = 1) -> dict:
    """Run or resume the calibration campaign of ``spec`` (module docstring); runs in this
    process use ``threads`` (the worker's threads per job), runs fanned out over an executor
    one each."""
    from dem.calibration.commands import RESPONSES

    s = CalibrationSpec.model_validate(spec)

    started = time.perf_counter()
    job_dir = Path(job_dir)
    job_dir.mkdir(parents=True, exist_ok=True)
    work = Path(checkpoint_dir) if checkpoint_dir is not None else job_dir / ".campaign"
    work.mkdir(parents=True, exist_ok=True)
    path = work / CAMPAIGN_FILE

    response_name = s.response
    if response_name not in RESPONSES:  # aor without the DEM's dependencies
        raise ValueError(f"response {response_name!r} is not available in this installation "
                         f"(available: {', '.join(RESPONSES)})")
    config = job_config(s, response_name)
    resume = path.exists()
    response = RESPONSES[response_name](config.fidelity)
    # worker.executors.InlineExecutor runs every submitted call at once, before the first
    # result is read; the campaign's own in-process executor runs them one by one, so a
    # stop request is seen between runs.
    if executor is None or _in_process(executor):
        executor = InProcessExecutor()
        if hasattr(response, "should_stop"):
            response.should_stop = should_stop  # lets a running DEM run stop within seconds
        if hasattr(response, "threads"):
            response.threads = threads
    tracker = JobProgress(config, progress, should_stop)
    tracker.check()
    progress(0.0, "resuming" if resume else "starting")  # the tracker's first report follows
    # A resumed job keeps the stored configuration (the spec of a job never changes).
    max_attempts = s.max_attempts
    options = dict(max_attempts=max_attempts, drop_failed=s.drop_failed,
                   steepest_patience=s.steepest_patience)
    campaign = Campaign(path, None if resume else config, response, executor, tracker,
                        resume=resume, **options)
    # A failed run is retried at once, as a resume would, until it finishes or gives up
    # (max_attempts identical failures); then the job fails naming it, or goes on without it
    # (drop_failed). Runs lost with a worker are bounded by the same number of rounds.
    for attempt in range(1, max_attempts + 1):
        try:
            final = campaign.run()
            break
        except RunsGaveUp:
            tracker.check()
            raise
        except CampaignRunError:
            tracker.check()
            if attempt == max_attempts:
                raise
            campaign = Campaign(path, None, response, executor, tracker, resume=True, **options)
        except Exception:
            tracker.check()  # a run stopped by the cancel request: Cancelled, not a failure
            raise
    tracker.check()
    progress(0.99, "writing results")
    _publish_runs(work / RUNS_FOLDER, job_dir / RUNS_FOLDER)
    summary = load_summary(path)
    plots = _plots(summary, job_dir)
    atomic.copy(path, job_dir / CAMPAIGN_FILE, mode=0o600)  # 0600, as mkstemp made them
    result = job_summary(final, summary, response_name, time.perf_counter() - started)
    result["files"] = sorted([CAMPAIGN_FILE, SUMMARY_FILE, *plots])
    result["runs_folder"] = RUNS_FOLDER
    atomic.write_text(job_dir / SUMMARY_FILE, json.dumps(result, indent=2, sort_keys=True),
                      mode=0o600, durable=True)
    progress(1.0, "done")
    return result
