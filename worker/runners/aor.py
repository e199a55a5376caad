"""Runner of the ``aor`` job kind: one funnel angle-of-repose test
(:func:`dem.experiments.angle_of_repose.run_aor`)."""
from __future__ import annotations

import json
from pathlib import Path

from dem.experiments.angle_of_repose import AOR_FIELDS, NoPile, run_aor
from dem.experiments.common import to_jsonable
from dem.io import read_group
from dem.specs import AorSpec
from worker.runners import cancellable


@cancellable
def run_aor_job(spec: dict | AorSpec, job_dir: Path, progress, should_stop, *,
                checkpoint_dir: Path = None, threads: int = 1) -> dict:
    """Service runner of the ``aor`` kind (:class:`dem.specs.AorSpec`: params, fidelity, seed).
    ``threads``: the worker's threads per job.  A run without a pile is a finished job: its result has ``angle_of_repose_deg`` null and the
    reason in ``no_pile``, and its aor.h5 can be fetched."""
    s = AorSpec.model_validate(spec)
    out = Path(job_dir) / "aor.h5"
    try:
        return run_aor(s.params, s.fidelity, s.seed, out, progress=progress,
                       should_stop=should_stop, checkpoint_dir=checkpoint_dir, threads=threads)
    except NoPile as exc:
        summary = json.loads(read_group(out, "summary")["json"])
        return to_jsonable({**{k: summary.get(k) for k in AOR_FIELDS}, "no_pile": str(exc)})
