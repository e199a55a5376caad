"""Reading a campaign file (:mod:`dem.calibration.campaign_file`) as plain data: what
:mod:`dem.calibration.plots`, ``dibble report`` and the service's campaign pages show."""
from __future__ import annotations

import json
from pathlib import Path

from .campaign_file import FORMAT_NAME, json_attr

__all__ = ["load_summary", "stage_order", "run_record", "STAGE_ORDER"]

STAGE_ORDER = ("pb", "steepest", "bbd", "surrogate", "ga", "verify")


def stage_order(name: str) -> tuple[int, int]:
    """Sort key: campaign order, refinement rounds (``ga-2``) after the first round."""
    base, _, round_text = name.partition("-")
    position = STAGE_ORDER.index(base) if base in STAGE_ORDER else len(STAGE_ORDER)
    return (int(round_text) if round_text.isdigit() else 0, position)


def run_record(key, attrs) -> dict:
    """One run of a stage as plain data: id, status, factors, replicate, value, error, timing."""
    spec = json.loads(attrs["spec"]) if "spec" in attrs else {}
    value = attrs.get("value")
    return {"run_id": spec.get("run_id", key), "status": str(attrs.get("status", "")),
            "factors": spec.get("factors", {}), "replicate": spec.get("replicate"),
            "value": float(value) if value is not None else None,
            "error": str(attrs["error"]) if "error" in attrs else None,
            "elapsed_s": float(attrs["elapsed_s"]) if "elapsed_s" in attrs else None,
            "attempts": int(attrs.get("attempts", 0)),
            "same_error_repeats": int(attrs["repeats"]) if "repeats" in attrs else None,
            "finished_utc": str(attrs.get("finished_utc", "")) or None}


def load_summary(path) -> dict:
    """Everything :func:`dem.calibration.plots` and ``dibble report`` need, as plain data."""
    import h5py

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"campaign file {path} does not exist")
    with h5py.File(path, "r") as h5:
        if h5.attrs.get("format") != FORMAT_NAME:
            raise ValueError(f"{path} is not a Dibble calibration campaign file")
        summary = {"config": json.loads(h5.attrs["config"]),
                   "response_setup": json_attr(h5, "response_setup"),
                   "status": str(h5.attrs.get("status", "")),
                   "wall_time_s": float(h5.attrs.get("wall_time_s", 0.0)),
                   "created_utc": str(h5.attrs.get("created_utc", "")) or None,
                   "final": json_attr(h5, "final"), "stages": {},
                   "sessions": json_attr(h5, "sessions", []),
                   "last_executor": json_attr(h5, "last_executor")}
        n_done = n_total = 0
        last_finished = ""
        for name in sorted(h5["stages"], key=stage_order):
            group = h5["stages"][name]
            entry = {"kind": str(group.attrs.get("kind", "")),
                     "complete": bool(group.attrs.get("complete", False)),
                     "outputs": json_attr(group, "outputs"),
                     "arrays": {k: group[k][()] for k in group if isinstance(group[k], h5py.Dataset)}}
            if "runs" in group:
                entry["runs"] = [run_record(k, group["runs"][k].attrs) for k in sorted(group["runs"])]
                statuses = [r["status"] for r in entry["runs"]]
                finished = [r["finished_utc"] or "" for r in entry["runs"]]
                last_finished = max([last_finished, *finished])
                entry["runs_done"] = sum(s in ("done", "undefined") for s in statuses)
                entry["runs_total"] = len(statuses)
                entry["runs_failed"] = sum(s == "error" for s in statuses)
                entry["runs_undefined"] = sum(s == "undefined" for s in statuses)
                entry["runs_skipped"] = sum(s == "skipped" for s in statuses)
                n_done += entry["runs_done"]
                n_total += entry["runs_total"]
            summary["stages"][name] = entry
        summary["runs_done"], summary["runs_total"] = n_done, n_total
        summary["last_run_finished_utc"] = last_finished or None
    return summary
