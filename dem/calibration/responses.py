"""Campaign responses backed by the DEM: the funnel angle of repose.

A campaign response is a picklable callable ``response(factors: dict, seed: int) -> float``
(see :mod:`dem.calibration.campaign`). :class:`AorResponse` runs the funnel test of
:mod:`dem.experiments.angle_of_repose` on the factor set A-G (the interaction-table
entries of the reference) and returns its angle of repose in degrees.

Two optional hooks of the campaign protocol are used here:

- ``for_campaign(path)``: the campaign binds the response to its file, so that every DEM
  run's result file is kept under ``<campaign stem>.runs/`` beside the campaign file
  (``<campaign stem>.runs/<stage>_<run>-r<replicate>.h5`` with its ``.xdmf`` and ``.png``);
- ``accepts_run_id``: the campaign passes the run id (``"pb:003-r0"``), which names that file.

A run that fails (the DEM blows up, the pile cannot be measured, the angle is not finite)
raises, so the campaign records the run as failed and retries it when resumed. A run whose
material never reaches the table (a clogged funnel: :class:`dem.experiments.angle_of_repose.NoPile`)
(or one that ends with most of the material still in the funnel) has no angle at all; its run
file is kept, and it raises :class:`dem.calibration.campaign.UndefinedResponse`, which the
steepest-ascent stage records as an undefined level and the other stages treat as a failure. A run's
files appear only when the run is complete: they are written in a hidden folder and moved
into place, the ``.h5`` last. A DEM run interrupted mid-way (worker killed) resumes from
its own checkpoint (``.<name>.checkpoint/``, kept until the run completes).
"""
from __future__ import annotations

import importlib.util
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, ClassVar, Mapping


def dem_available() -> bool:
    """Whether the DEM experiments (and their compiled engine's dependencies) are installed."""
    try:
        return (importlib.util.find_spec("dem.experiments.angle_of_repose") is not None
                and importlib.util.find_spec("numba") is not None)
    except (ImportError, ValueError):
        return False


def runs_dir_for(campaign_path) -> Path:
    """The folder holding the DEM run files of the campaign file ``campaign_path``."""
    path = Path(campaign_path)
    return path.with_name(path.stem + ".runs")


def run_file_name(run_id: str) -> str:
    """``"pb:003-r0"`` -> ``"pb_003-r0"`` (no extension)."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in str(run_id))


@dataclass
class AorResponse:
    """The DEM funnel angle of repose [deg] as a campaign response.

    ``fidelity``: the preset of :mod:`dem.experiments.fidelity` (quick, standard, paper);
    ``runs_dir``: where run files are kept (None: in a temporary folder, then discarded);
    ``threads``: engine threads per run (1 when runs go to a process pool).
    ``should_stop``: an optional stop request polled during a run; used only when the
    response runs in the calling process (it is dropped when the response is pickled).
    """

    fidelity: str = "standard"
    runs_dir: str | None = None
    threads: int = 1
    should_stop: Callable[[], bool] | None = field(default=None, repr=False, compare=False)

    accepts_run_id: ClassVar[bool] = True

    def for_campaign(self, campaign_path) -> "AorResponse":
        """A copy that keeps its run files beside the campaign file ``campaign_path``."""
        return replace(self, runs_dir=str(runs_dir_for(campaign_path)))

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["should_stop"] = None  # a local callable; never sent to another process
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)

    def setup(self) -> dict:
        """The experiment every run of a campaign must share: the fidelity's repose preset
        (particles, coarse-graining, geometry, pour), its cohesion scaling rule, the contact
        law's sub-models (:mod:`dem.contact.law`) and the angle's rule (the mean over views)."""
        from dem.experiments.fidelity import get_fidelity
        from dem.parameter_sets import NAMED_EXTRAS, load_parameters

        fid = get_fidelity(self.fidelity)
        ps = load_parameters(self.parameters({}))
        return {"experiment": "angle_of_repose", "fidelity": fid.name,
                "aor_preset": dict(fid.to_dict()["aor"]), "cohesion_scaling": fid.cohesion_scaling,
                "contact_law": {k: ps.extras[k] for k in NAMED_EXTRAS},
                "angle": "mean over 8 views"}

    @staticmethod
    def parameters(factors: Mapping[str, float]) -> dict:
        """The parameter dict handed to the DEM: ``{"factors": {name: value}}``."""
        return {"factors": {str(k): float(v) for k, v in factors.items()}}

    def run(self, factors: Mapping[str, float], seed: int, run_id: str | None = None) -> dict:
        """Run the DEM once; return the experiment's summary dict (raises on failure)."""
        from dem.experiments.angle_of_repose import NoPile, run_aor

        name = run_file_name(run_id) if run_id else f"aor-seed{int(seed)}"
        if self.runs_dir is None:
            with tempfile.TemporaryDirectory(prefix="dibble-aor-") as tmp:
                return run_aor(self.parameters(factors), self.fidelity, int(seed),
                               Path(tmp) / f"{name}.h5", should_stop=self.should_stop,
                               threads=int(self.threads))
        runs = Path(self.runs_dir)
        runs.mkdir(parents=True, exist_ok=True)
        staging = runs / f".{name}.partial"
        checkpoint = runs / f".{name}.checkpoint"
        if staging.exists():
            shutil.rmtree(staging)
        staging.mkdir()
        checkpoint.mkdir(exist_ok=True)
        try:
            try:
                result = run_aor(self.parameters(factors), self.fidelity, int(seed),
                                 staging / f"{name}.h5", should_stop=self.should_stop,
                                 checkpoint_dir=checkpoint, threads=int(self.threads))
            except NoPile as exc:   # a complete run without a pile: its file is kept to look at
                _move_into_place(staging, runs)
                shutil.rmtree(checkpoint, ignore_errors=True)
                raise NoPile(str(exc).replace(str(staging / f"{name}.h5"), str(runs / f"{name}.h5"))) from None
            _check_angle(result)
            _move_into_place(staging, runs)
            result = dict(result, png=str(runs / f"{name}.png"), file=str(runs / f"{name}.h5"))
            shutil.rmtree(checkpoint, ignore_errors=True)
            return result
        finally:
            shutil.rmtree(staging, ignore_errors=True)
            try:  # a failed or stopped run keeps its checkpoint (if any) for the retry
                checkpoint.rmdir()
            except OSError:
                pass

    def __call__(self, factors: Mapping[str, float], seed: int, run_id: str | None = None) -> float:
        from dem.experiments.angle_of_repose import NoPile

        from .campaign import UndefinedResponse
        try:
            return _check_angle(self.run(factors, seed, run_id))
        except NoPile as exc:    # the material did not reach the table: no angle exists
            raise UndefinedResponse(str(exc)) from exc


def _move_into_place(staging: Path, runs: Path) -> None:
    """Move a finished run's files from ``staging`` to ``runs``; the .h5 moves last (its
    presence marks a complete run)."""
    for item in sorted(staging.iterdir(), key=lambda p: p.suffix == ".h5"):
        os.replace(item, runs / item.name)


def _check_angle(result: Mapping) -> float:
    angle = result.get("angle_of_repose_deg")
    if angle is None or not math.isfinite(float(angle)):
        raise ValueError(f"the DEM run gave no finite angle of repose ({angle!r})")
    return float(angle)
