"""The log of a job: timestamped lines in ``log.txt`` in the job's folder.

Each line is written by the process that holds the job record when the line happens:

- the service: the job is queued, a queued job is cancelled, a cancel is requested;
- the worker that claimed it: the claim (with the attempt), progress messages (stage changes
  and the runner's messages, at most one line per second, :class:`ProgressLog`), the end
  (done, failed with its error, cancelled, given back to the queue);
- whichever process finds a lost lease: re-queued (a retry) or failed.

A line is ``2026-12-22T10:15:02.123Z <text>`` (UTC), one line per event: newlines in the text
are written as `` | ``. Every line is appended with a single ``write`` to a file opened with
``O_APPEND``, so the lines of several processes never mix within a line. Writing a line
never fails a job: an unwritable folder loses the line, nothing else.

The log is not a result file: ``GET /jobs/{id}/files`` does not list it, ``GET /jobs/{id}/log``
serves its tail.
"""
from __future__ import annotations

import os
import re
import threading
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

LOG_NAME = "log.txt"
#: longest line text kept (an error message is at most 4000 characters in the store)
MAX_TEXT = 4000
_NEWLINES = re.compile(r"\s*[\r\n]+\s*")
_NUMBERS = re.compile(r"[-+]?\d[\d.,:eE+-]*")


def log_path(job_dir: str | os.PathLike) -> Path:
    """The log file of the job whose folder is ``job_dir``."""
    return Path(job_dir) / LOG_NAME


def stamp(t: float | None = None) -> str:
    """UTC time as ``2026-12-22T10:15:02.123Z``."""
    d = datetime.fromtimestamp(time.time() if t is None else t, timezone.utc)
    return d.strftime("%Y-%m-%dT%H:%M:%S.") + f"{d.microsecond // 1000:03d}Z"


def append(job_dir: str | os.PathLike, text: str, t: float | None = None) -> bool:
    """Append one timestamped line to the job's log (creating its folder); False where it
    could not be written."""
    text = _NEWLINES.sub(" | ", str(text).strip())[:MAX_TEXT]
    line = f"{stamp(t)} {text}\n".encode("utf-8", "replace")
    try:
        folder = Path(job_dir)
        folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(folder / LOG_NAME, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line)
        finally:
            os.close(fd)
        return True
    except OSError:
        return False


def tail(path: str | os.PathLike, n: int, block: int = 64 * 1024) -> list[str]:
    """The last ``n`` lines of a text file (read backwards from its end); [] when it is
    missing."""
    try:
        fh = open(path, "rb")
    except FileNotFoundError:
        return []
    with fh:
        fh.seek(0, os.SEEK_END)
        pos = fh.tell()
        data = b""
        while pos > 0 and data.count(b"\n") <= n:
            step = min(block, pos)
            pos -= step
            fh.seek(pos)
            data = fh.read(step) + data
    lines = data.decode("utf-8", "replace").splitlines()
    return lines[-n:] if n > 0 else []


def stage_of(message: str) -> str:
    """The words of a progress message without its numbers: two messages of one stage
    ("step 3/80", "step 4/80") have the same words."""
    return _NUMBERS.sub("#", message).strip()


class ProgressLog:
    """A running job's progress messages as log lines: about one a second.

    :meth:`report` takes every message the runner sends. A message whose stage
    (:func:`stage_of`) differs from the last logged one is a stage change: it is logged at once
    unless the last progress line is under ``stage_gap_s`` old. Any other message is logged when
    the last progress line is ``interval_s`` old. A message that is not due yet is held back,
    and the newest held message is logged by :meth:`flush` (the worker's heartbeat calls it)
    once it is due, or when the job ends (``force``). A held stage change is not replaced by
    later messages of its stage, so only a stage that lasts under ``stage_gap_s`` can go
    unlogged.
    """

    def __init__(self, write: Callable[[str], object], interval_s: float = 1.0,
                 stage_gap_s: float = 0.2, clock: Callable[[], float] = time.monotonic):
        self.write, self.clock = write, clock
        self.interval_s, self.stage_gap_s = float(interval_s), float(stage_gap_s)
        self._lock = threading.Lock()
        self._last_at: float | None = None
        self._last_stage: str | None = None
        self._pending: tuple[str, str, bool] | None = None  # (line, stage, a stage change)

    def report(self, fraction: float | None, message: str | None) -> None:
        if not message:
            return
        text = str(message)
        line = text if fraction is None else f"{round(100 * fraction)} % {text}"
        stage = stage_of(text)
        with self._lock:
            held = self._pending
            if held is not None and held[2] and held[1] == stage:
                return  # keep the held stage change; this message is of the same stage
            self._pending = (line, stage, stage != self._last_stage)
            self._emit_if_due()

    def flush(self, force: bool = False) -> None:
        with self._lock:
            self._emit_if_due(force)

    def _emit_if_due(self, force: bool = False) -> None:
        if self._pending is None:
            return
        line, stage, change = self._pending
        now = self.clock()
        gap = self.stage_gap_s if change else self.interval_s
        if not force and self._last_at is not None and now - self._last_at < gap:
            return
        self._pending, self._last_at, self._last_stage = None, now, stage
        try:
            self.write(line)
        except Exception:  # a log line never fails a job
            pass
