"""Routes of the browser UI.

Pages (static HTML, no token: the data they show comes from the token-protected JSON API,
with the token the page keeps in ``sessionStorage``)::

    GET /                   the jobs table, live
    GET /submit             a form per job kind, generated from /openapi.json
    GET /job/{id}           one job: spec, progress stages, result, files, profiles
    GET /campaign/{id}      a calibration job stage by stage
    GET /compare?ids=a,b    press or repose results side by side (&sets=x,y: parameter sets)
    GET /web/static/{name}  the pages' scripts, styles and the vendored uPlot

None of these is in the OpenAPI description. Three read-only JSON routes are, behind the
token like the rest of the API:

    GET /jobs/{id}/profiles   hole profiles from the job's HDF5 files (press, press-grid,
                              diagnosis): the contour, the sampled depths, the measured data
    GET /jobs/{id}/campaign   a calibration campaign's stages, runs and fits (campaign.h5)
    GET /jobs/{id}/repose     the measured pile of an aor job (aor.h5): angles, views,
                              height, base, the fitted flanks

They only open ``*.h5`` files directly inside the job's folder (or its ``checkpoint/``
campaign file), read-only, never following a link.
"""
from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Literal

from fastapi import APIRouter, Depends, HTTPException
from fastapi.responses import FileResponse
from pydantic import BaseModel, Field

from dem.experiments.common import to_jsonable
from dem.io import open_result
from service.auth import require_token

STATIC = Path(__file__).parent / "static"
PAGES = {"/": "jobs.html", "/submit": "submit.html", "/job/{job_id}": "job.html",
         "/campaign/{job_id}": "campaign.html", "/compare": "compare.html"}
STATIC_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                ".css": "text/css; charset=utf-8", ".txt": "text/plain; charset=utf-8",
                ".svg": "image/svg+xml"}
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
#: the pages load scripts, styles and images from the service only; results' PNGs are blob: URLs
CSP = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
       "img-src 'self' blob: data:; connect-src 'self'; object-src 'none'; base-uri 'none'; "
       "frame-ancestors 'none'; form-action 'self'")
CAMPAIGN_FILE = "campaign.h5"


# -- response models ------------------------------------------------------------------
class HoleProfile(BaseModel):
    """One pressed hole: the simulated contour and sampled depths, and the measured data."""

    file: str = Field(..., description="the job's HDF5 file it was read from")
    complete: bool = Field(..., description="false for the files of a cancelled or failed job")
    label: str
    pressing_depth_mm: float
    speed_mm_s: float | None
    head_angle_deg: float | None = None
    profile_x_mm: list[float] = Field(..., description="contour: x from the axis [mm]")
    profile_depth_mm: list[float | None] = Field(..., description="contour: depth below the "
                                                 "undisturbed surface [mm]")
    sample_x_mm: list[float] = Field(..., description="the sampling points [mm]")
    sample_depth_mm: list[float | None] = Field(..., description="depth at them [mm]")
    mean_depth_mm: float | None = Field(None, description="simulated Z_S [mm]")
    centre_depth_mm: float | None = None
    measured_mean_depth_mm: float | None = Field(None, description="measured Z_E [mm], "
                                                 "null where the condition was not measured")
    deviation_mm: float | None = Field(None, description="Z_S - Z_E [mm]")
    measured_centre_range_mm: list[float] | None = None
    measured_end_range_mm: list[float] | None = None


class Observation(BaseModel):
    """One measured quantity of a diagnosis and its simulated values."""

    kind: str = Field(..., description="mean, centre, end or point")
    phase: str
    depth_mm: float
    speed_mm_s: float | None = Field(None, description="null where it pools several speeds")
    x_mm: float | None = None
    measured_mm: float | None
    simulated_mm: float | None = Field(None, description="the baseline simulation")
    best_mm: float | None = Field(None, description="the best candidate's held-out prediction")


class Profiles(BaseModel):
    job_id: str
    kind: str
    holes: list[HoleProfile]
    observations: list[Observation]
    best_effect: str | None = None
    unreadable: list[str] = Field([], description="HDF5 files that could not be read, and why")


class FlankFit(BaseModel):
    """The straight line fitted to one flank of the pile's front view: u = u_at_table + du_dh h
    (u from the pile axis, h above the table)."""

    angle_deg: float | None = Field(None, description="the flank's angle to the table [deg]")
    u_at_table_mm: float | None = Field(None, description="where the line meets the table [mm]")
    du_dh: float | None = Field(None, description="the line's du/dh")
    slope: float | None = Field(None, description="dh/du (+-1e12 for a vertical flank)")
    intercept_mm: float | None = Field(None, description="h at u = 0 [mm]")
    r2: float | None = None
    rms_residual_mm: float | None = None
    n_points: int | None = None
    u_min_mm: float | None = None
    u_max_mm: float | None = None


class Pile(BaseModel):
    """The pile of one repose result file, as the test measured it."""

    file: str = Field(..., description="the job's HDF5 file it was read from")
    complete: bool = Field(..., description="false for the files of a cancelled or failed job")
    angle_of_repose_deg: float | None = Field(None, description="the simulated angle: the mean "
                                              "over the views [deg]; null without a pile")
    front_view_deg: float | None = Field(None, description="the front view's angle [deg]")
    left_deg: float | None = Field(None, description="the front view's left flank [deg]")
    right_deg: float | None = Field(None, description="the front view's right flank [deg]")
    views_sd_deg: float | None = Field(None, description="standard deviation over the views")
    view_azimuths_deg: list[float] = []
    view_angles_deg: list[float | None] = Field([], description="each view's angle [deg]")
    pile_height_mm: float | None = Field(None, description="top of the front view's silhouette")
    base_width_mm: float | None = Field(None, description="between the fitted flanks' feet")
    footprint_width_mm: float | None = Field(None, description="the silhouette's full width")
    apex_u_mm: float | None = Field(None, description="the apex from the pile axis [mm]")
    left_fit: FlankFit | None = None
    right_fit: FlankFit | None = None
    pixel_size_mm: float | None = None
    pile_particles: int | None = Field(None, description="particles measured in the pile")
    particles: int | None = Field(None, description="particles in the run")
    held_in_funnel_fraction: float | None = None
    at_rest: bool | None = None
    measured_deg: float | None = Field(None, description="the measured angle it is compared "
                                       "with [deg] (the paper's 32.86)")
    sim_time_s: float | None = None
    wall_time_s: float | None = None
    no_pile: str | None = Field(None, description="why there is no pile to measure, if so")


class Repose(BaseModel):
    job_id: str
    kind: str
    piles: list[Pile]
    unreadable: list[str] = Field([], description="HDF5 files that could not be read, and why")


class CampaignStage(BaseModel):
    name: str
    kind: str
    complete: bool
    outputs: dict[str, Any] | None
    arrays: dict[str, Any] = Field(..., description="the stage's datasets, as nested lists")
    runs: list[dict[str, Any]] | None = None
    runs_done: int | None = None
    runs_total: int | None = None
    runs_failed: int | None = None


class CampaignView(BaseModel):
    """A calibration campaign as its file holds it (the live checkpoint while it runs)."""

    job_id: str
    source: Literal["result", "checkpoint"]
    status: str
    config: dict[str, Any]
    final: dict[str, Any] | None
    runs_done: int
    runs_total: int
    wall_time_s: float | None
    created_utc: str | None
    stages: list[CampaignStage]


# -- helpers ----------------------------------------------------------------------------
def _readable(path: Path, folder: Path) -> bool:
    """A regular file directly inside ``folder``, not a link, not being written."""
    return (path.is_file() and not path.is_symlink() and path.resolve().parent == folder
            and not path.name.startswith(".") and not path.name.endswith((".partial", ".tmp")))


def _text(value: Any) -> str:
    return value.decode("utf-8") if isinstance(value, bytes) else str(value)


def _read_profiles(path: Path) -> tuple[list[dict], list[dict], str | None]:
    """Holes (a ``measurement`` group) and diagnosis observations of one HDF5 file."""
    import h5py

    holes, observations, best = [], [], None
    with open_result(path) as f:
        complete = bool(f.attrs.get("complete", False))
        if "measurement" in f and "json" in f["measurement"].attrs:
            hole = to_jsonable(json.loads(_text(f["measurement"].attrs["json"])))
            keep = {k: hole.get(k) for k in HoleProfile.model_fields if k in hole}
            holes.append({**keep, "file": path.name, "complete": complete,
                          "label": str(hole.get("label") or path.stem)})
        if "observations" in f:
            obs = f["observations"]
            best = _text(f.attrs["best_effect"]) if "best_effect" in f.attrs else None
            column = {k: to_jsonable(obs[k][()]) for k in obs if isinstance(obs[k], h5py.Dataset)}
            n = len(column.get("measured_mm", []))
            best_pred = None
            if best and f"candidates/{best}/heldout_prediction_mm" in f:
                best_pred = to_jsonable(f[f"candidates/{best}/heldout_prediction_mm"][()])
            for i in range(n):
                def at(name, cast=float):
                    values = column.get(name)
                    v = values[i] if values is not None and i < len(values) else None
                    return None if v is None else cast(_text(v) if cast is str else v)
                observations.append({
                    "kind": at("kind", str), "phase": at("phase", str), "depth_mm": at("depth_mm"),
                    "speed_mm_s": at("speed_mm_s"), "x_mm": at("x_mm"),
                    "measured_mm": at("measured_mm"), "simulated_mm": at("baseline_mm"),
                    "best_mm": None if best_pred is None else best_pred[i]})
    return holes, observations, best


def _read_pile(path: Path) -> dict | None:
    """The pile of a repose result file (its ``measurement`` and ``summary`` groups); None for
    files of other kinds."""
    with open_result(path) as f:
        if _text(f.attrs.get("kind", "")) != "aor" or "summary" not in f:
            return None
        complete = bool(f.attrs.get("complete", False))
        summary = json.loads(_text(f["summary"].attrs["json"]))
        details = json.loads(_text(f["summary"].attrs.get("details_json", "{}")))
        measured = {}
        if "measurement" in f and "json" in f["measurement"].attrs:
            measured = json.loads(_text(f["measurement"].attrs["json"]))
    pile = {k: summary.get(k) for k in ("angle_of_repose_deg", "front_view_deg", "left_deg",
                                        "right_deg", "views_sd_deg", "particles", "sim_time_s",
                                        "wall_time_s")}
    pile.update({k: measured.get(k) for k in ("view_azimuths_deg", "view_angles_deg",
                                              "pile_height_mm", "base_width_mm",
                                              "footprint_width_mm", "apex_u_mm",
                                              "pixel_size_mm")})
    for side in ("left_fit", "right_fit"):
        fit = measured.get(side)
        pile[side] = {k: fit.get(k) for k in FlankFit.model_fields} if isinstance(fit, dict) \
            else None
    pile.update({k: details.get(k) for k in ("pile_particles", "held_in_funnel_fraction",
                                             "at_rest")})
    pile["measured_deg"] = details.get("measured_paper_deg")
    pile["no_pile"] = details.get("no_pile") or measured.get("no_pile") or summary.get("no_pile")
    pile["view_azimuths_deg"] = pile["view_azimuths_deg"] or []
    pile["view_angles_deg"] = pile["view_angles_deg"] or []
    return to_jsonable({**pile, "file": path.name, "complete": complete})


def _h5_files(folder: Path) -> list[Path]:
    files = sorted(folder.glob("*.h5")) if folder.is_dir() else []
    return [p for p in files if _readable(p, folder)]


# -- the router -------------------------------------------------------------------------
def web_router(config, store) -> APIRouter:
    """The pages, their static files and the three JSON routes they add to the API."""
    from service.app import Problem, _get_job  # service.app includes this router

    web = APIRouter()
    pages = APIRouter(include_in_schema=False)

    def page(name: str):
        def serve() -> FileResponse:
            return FileResponse(STATIC / name, media_type=STATIC_TYPES[".html"],
                                headers={"Content-Security-Policy": CSP,
                                         "Cache-Control": "no-cache",
                                         "X-Content-Type-Options": "nosniff"})
        serve.__name__ = f"page_{Path(name).stem}"
        return serve

    for path, name in PAGES.items():
        pages.add_api_route(path, page(name), methods=["GET"])

    @pages.get("/web/static/{name}")
    def static_file(name: str) -> FileResponse:
        path = STATIC / name
        missing = HTTPException(404, detail=f"no static file {name!r}")
        if not _NAME.match(name) or path.suffix not in STATIC_TYPES or \
                not _readable(path, STATIC.resolve()):
            raise missing
        return FileResponse(path, media_type=STATIC_TYPES[path.suffix],
                            headers={"Cache-Control": "no-cache",
                                     "X-Content-Type-Options": "nosniff"})

    guarded = config.token is not None
    data = APIRouter(
        dependencies=[Depends(require_token)] if guarded else [],
        responses={401: {"model": Problem, "description": "missing or wrong token",
                         "headers": {"WWW-Authenticate": {"schema": {"type": "string"},
                                                          "description": "Bearer"}}}}
        if guarded else {})

    @data.get("/jobs/{job_id}/profiles", response_model=Profiles, tags=["results"],
              responses={404: {"model": Problem, "description": "unknown job"}})
    def job_profiles(job_id: str) -> dict:
        """Hole profiles of a press, press-grid or diagnosis job, read from its HDF5 files.

        Every pressed hole (the ``measurement`` group of a pressing result): the simulated
        contour and sampled depths with the measured mean depth Z_E and the measured centre
        and end ranges; a diagnosis' observations (measured, baseline, best candidate).
        Empty lists while nothing is written yet, and for kinds without profiles.
        """
        job = _get_job(store, job_id)
        folder = store.job_dir(job_id).resolve()
        holes, observations, best, unreadable = [], [], None, []
        for path in _h5_files(folder):
            try:
                h, o, b = _read_profiles(path)
            except Exception as exc:  # a damaged or foreign file: say so, serve the rest
                unreadable.append(f"{path.name}: {type(exc).__name__}: {exc}"[:500])
                continue
            holes += h
            observations += o
            best = best or b
        holes.sort(key=lambda h: (h["pressing_depth_mm"], h.get("speed_mm_s") or 0, h["file"]))
        return {"job_id": job_id, "kind": job["kind"], "holes": holes,
                "observations": observations, "best_effect": best, "unreadable": unreadable}

    @data.get("/jobs/{job_id}/repose", response_model=Repose, tags=["results"],
              responses={404: {"model": Problem, "description": "unknown job"}})
    def job_repose(job_id: str) -> dict:
        """The measured pile of an angle-of-repose (aor) job, read from its HDF5 file.

        The simulated angle (the mean over the views) and the front view's, with its left and
        right flanks, each view's angle, the pile's height, base and footprint widths, and the
        straight lines fitted to the front view's flanks; a run without a pile says why in
        ``no_pile``. An empty list while nothing is written yet, and for other kinds.
        """
        job = _get_job(store, job_id)
        folder = store.job_dir(job_id).resolve()
        piles, unreadable = [], []
        for path in _h5_files(folder):
            try:
                pile = _read_pile(path)
            except Exception as exc:  # a damaged or foreign file: say so, serve the rest
                unreadable.append(f"{path.name}: {type(exc).__name__}: {exc}"[:500])
                continue
            if pile is not None:
                piles.append(pile)
        return {"job_id": job_id, "kind": job["kind"], "piles": piles, "unreadable": unreadable}

    @data.get("/jobs/{job_id}/campaign", response_model=CampaignView, tags=["results"],
              responses={404: {"model": Problem, "description": "unknown job, or not a "
                                                               "calibration job"},
                         409: {"model": Problem, "description": "no campaign file yet"}})
    def job_campaign(job_id: str) -> dict:
        """The stages of a calibration job's campaign: each stage's outputs, arrays and runs.

        Read from the job's ``campaign.h5`` once it is done, from its checkpoint while it
        runs (the campaign file is replaced atomically on every update).
        """
        job = _get_job(store, job_id)
        if job["kind"] != "calibration":
            raise HTTPException(404, detail=f"job {job_id} is a {job['kind']} job; only "
                                            "calibration jobs have a campaign")
        folder = store.job_dir(job_id).resolve()
        for source, path in (("result", folder / CAMPAIGN_FILE),
                             ("checkpoint", folder / "checkpoint" / CAMPAIGN_FILE)):
            if _readable(path, path.parent if source == "checkpoint" else folder):
                break
        else:
            raise HTTPException(409, detail=f"job {job_id} is {job['state']} and has no "
                                            "campaign file yet")
        try:
            from dem.calibration.campaign import load_summary

            summary = load_summary(path)
        except ImportError as exc:
            raise HTTPException(409, detail=f"campaign files cannot be read here: {exc}") \
                from None
        except Exception as exc:
            raise HTTPException(409, detail=f"the campaign file of job {job_id} cannot be "
                                            f"read now: {type(exc).__name__}: {exc}") from None
        stages = []
        for name, entry in summary["stages"].items():
            stages.append(to_jsonable({"name": name, **{k: entry.get(k) for k in (
                "kind", "complete", "outputs", "arrays", "runs", "runs_done", "runs_total",
                "runs_failed")}}))
            stages[-1]["arrays"] = stages[-1]["arrays"] or {}
        return to_jsonable({"job_id": job_id, "source": source, "status": summary["status"],
                       "config": summary["config"], "final": summary["final"],
                       "runs_done": summary["runs_done"], "runs_total": summary["runs_total"],
                       "wall_time_s": summary["wall_time_s"],
                       "created_utc": summary["created_utc"], "stages": stages})

    web.include_router(pages)
    web.include_router(data)
    return web
