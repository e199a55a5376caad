"""The durable job store: one SQLite database (WAL mode) under a data directory.

Layout of a data directory::

    DATA/dibble.sqlite3     the job table (plus -wal/-shm while open)
    DATA/jobs/<id>/         the files of job <id>; checkpoint/ holds resume state,
                            log.txt the job's log (:mod:`worker.joblog`)

A job moves ``queued -> running -> done | failed | cancelled``. A worker claims a
job with a lease (owner + expiry) and renews it with heartbeats; a lease that
expires (its worker died) puts the job back in the queue, up to ``max_attempts``
claims. Every transition is one transaction, so claiming is atomic across
threads and processes. Each call opens its own short-lived connection, which
keeps the store safe to use from threads and from forked or spawned processes.

Every transition also appends a line to the job's ``log.txt``, written after its
transaction by the process that made it (:mod:`worker.joblog`): queued, claimed (with
the attempt), cancel requested, re-queued or failed after a lost lease, done, failed
(with the error), cancelled, given back.
"""
from __future__ import annotations

import json
import math
import os
import sqlite3
import time
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from worker import joblog

STATES = ("queued", "running", "done", "failed", "cancelled")
FINAL_STATES = ("done", "failed", "cancelled")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id               TEXT PRIMARY KEY,
    kind             TEXT NOT NULL,
    spec             TEXT NOT NULL,
    state            TEXT NOT NULL DEFAULT 'queued',
    progress         REAL NOT NULL DEFAULT 0,
    stage            TEXT NOT NULL DEFAULT '',
    eta_s            REAL,
    error            TEXT,
    result           TEXT,
    attempts         INTEGER NOT NULL DEFAULT 0,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    lease_owner      TEXT,
    lease_expires    REAL,
    heartbeat_at     REAL,
    created_at       REAL NOT NULL,
    started_at       REAL,
    attempt_started  REAL,
    finished_at      REAL,
    updated_at       REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS jobs_state ON jobs (state, created_at);
"""


class JobNotFound(KeyError):
    """No job with that id."""


def _clean_json(value: Any) -> Any:
    """Make a summary strict JSON: NaN/inf -> None, numpy scalars/arrays -> lists."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _clean_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean_json(v) for v in value]
    if isinstance(value, (str, int, bool)) or value is None:
        return value
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return _clean_json(value.tolist())
    raise TypeError(f"value of type {type(value).__name__} is not JSON data")


def dumps(value: Any) -> str:
    """Strict JSON text of ``value`` (see :func:`_clean_json`)."""
    return json.dumps(_clean_json(value), allow_nan=False)


class JobStore:
    """Jobs in ``DATA/dibble.sqlite3``; safe across threads and processes.

    Parameters
    ----------
    data_dir : path
        Directory for the database and the job folders (created if missing).
    max_attempts : int
        Claims a job may have before a lost lease fails it instead of re-queuing.
    """

    def __init__(self, data_dir: str | os.PathLike, max_attempts: int = 3):
        self.data_dir = Path(data_dir).expanduser().resolve()
        self.jobs_dir = self.data_dir / "jobs"
        self.jobs_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.data_dir / "dibble.sqlite3"
        self.max_attempts = max_attempts
        with self._connect() as db:
            db.execute("PRAGMA journal_mode=WAL")
            db.executescript(_SCHEMA)

    # -- plumbing ---------------------------------------------------------------
    @contextmanager
    def _connect(self) -> Iterator[sqlite3.Connection]:
        db = sqlite3.connect(self.path, timeout=30, isolation_level=None)
        db.row_factory = sqlite3.Row
        db.execute("PRAGMA busy_timeout=30000")
        db.execute("PRAGMA synchronous=NORMAL")
        try:
            yield db
        finally:
            db.close()

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        with self._connect() as db:
            db.execute("BEGIN IMMEDIATE")
            try:
                yield db
            except BaseException:
                db.execute("ROLLBACK")
                raise
            db.execute("COMMIT")

    def journal_mode(self) -> str:
        """The database's journal mode (``wal`` once opened)."""
        with self._connect() as db:
            return db.execute("PRAGMA journal_mode").fetchone()[0]

    def job_dir(self, job_id: str) -> Path:
        """The folder of a job's files (not created)."""
        return self.jobs_dir / job_id

    def log(self, job_id: str, text: str) -> bool:
        """Append a line to the job's log (:func:`worker.joblog.append`); never raises."""
        return joblog.append(self.job_dir(job_id), text)

    def _log_all(self, lines: list[tuple[str, str]]) -> None:
        for job_id, text in lines:
            self.log(job_id, text)

    # -- client side ------------------------------------------------------------
    def submit(self, kind: str, spec: dict, max_queued: int | None = None) -> str | None:
        """Queue a job and return its id; None when ``max_queued`` jobs already wait."""
        now = time.time()
        job_id = uuid.uuid4().hex[:12]
        with self._transaction() as db:
            if max_queued is not None:
                (queued,) = db.execute(
                    "SELECT COUNT(*) FROM jobs WHERE state='queued'"
                ).fetchone()
                if queued >= max_queued:
                    return None
            db.execute(
                "INSERT INTO jobs (id, kind, spec, created_at, updated_at) VALUES (?,?,?,?,?)",
                (job_id, kind, dumps(spec), now, now),
            )
        self.log(job_id, f"queued: a {kind} job")
        return job_id

    def get(self, job_id: str) -> dict:
        """One job as a dict; raises :class:`JobNotFound`."""
        with self._connect() as db:
            row = db.execute("SELECT * FROM jobs WHERE id=?", (job_id,)).fetchone()
        if row is None:
            raise JobNotFound(job_id)
        return self._row(row)

    def list_jobs(self, state: str | None = None, kind: str | None = None,
             limit: int = 100) -> list[dict]:
        """Jobs, newest first, optionally filtered by state and kind."""
        sql, args = "SELECT * FROM jobs WHERE 1=1", []
        if state:
            sql += " AND state=?"
            args.append(state)
        if kind:
            sql += " AND kind=?"
            args.append(kind)
        sql += " ORDER BY created_at DESC, rowid DESC LIMIT ?"
        args.append(int(limit))
        with self._connect() as db:
            return [self._row(r) for r in db.execute(sql, args).fetchall()]

    def counts(self) -> dict[str, int]:
        """Number of jobs per state."""
        with self._connect() as db:
            rows = db.execute("SELECT state, COUNT(*) FROM jobs GROUP BY state").fetchall()
        out = dict.fromkeys(STATES, 0)
        out.update({state: n for state, n in rows})
        return out

    def cancel(self, job_id: str) -> dict:
        """Cancel a job: a queued one at once, a running one at its next heartbeat.

        Returns the job after the request; final jobs are returned unchanged.
        """
        now = time.time()
        line = None
        with self._transaction() as db:
            row = db.execute("SELECT state, cancel_requested FROM jobs WHERE id=?",
                             (job_id,)).fetchone()
            if row is None:
                raise JobNotFound(job_id)
            if row["state"] == "queued":
                db.execute(
                    "UPDATE jobs SET state='cancelled', cancel_requested=1, finished_at=?,"
                    " updated_at=?, stage='cancelled' WHERE id=?", (now, now, job_id))
                line = "cancelled while queued"
            elif row["state"] == "running":
                db.execute("UPDATE jobs SET cancel_requested=1, updated_at=? WHERE id=?",
                           (now, job_id))
                line = None if row["cancel_requested"] else \
                    "cancel requested; the worker stops the job at its next heartbeat"
        if line:
            self.log(job_id, line)
        return self.get(job_id)

    # -- worker side ------------------------------------------------------------
    def requeue_expired(self, db: sqlite3.Connection | None = None) -> int:
        """Put jobs whose lease ran out back in the queue (or end them); returns count.

        Within a caller's transaction (``db``) the log lines are the caller's to write:
        :meth:`_requeue_expired` returns them."""
        if db is None:
            with self._transaction() as db:
                lines = self._requeue_expired(db)
            self._log_all(lines)
            return len(lines)
        return len(self._requeue_expired(db))

    def _requeue_expired(self, db: sqlite3.Connection) -> list[tuple[str, str]]:
        """:meth:`requeue_expired` in ``db``'s transaction; the log lines of what it did."""
        now = time.time()
        lines = []
        rows = db.execute(
            "SELECT id, attempts, cancel_requested, lease_owner FROM jobs"
            " WHERE state='running' AND lease_expires < ?", (now,)).fetchall()
        for row in rows:
            lost = f"the lease of worker {row['lease_owner']} expired"
            if row["cancel_requested"]:
                db.execute(
                    "UPDATE jobs SET state='cancelled', lease_owner=NULL, lease_expires=NULL,"
                    " finished_at=?, updated_at=?, stage='cancelled', eta_s=NULL WHERE id=?",
                    (now, now, row["id"]))
                lines.append((row["id"], f"cancelled: {lost} after the cancel request"))
            elif row["attempts"] >= self.max_attempts:
                error = (f"its worker was lost {row['attempts']} times "
                         f"(last: {row['lease_owner']}); giving up")
                db.execute(
                    "UPDATE jobs SET state='failed', lease_owner=NULL, lease_expires=NULL,"
                    " finished_at=?, updated_at=?, eta_s=NULL, error=? WHERE id=?",
                    (now, now, error, row["id"]))
                lines.append((row["id"], f"failed: {error}"))
            else:
                db.execute(
                    "UPDATE jobs SET state='queued', lease_owner=NULL, lease_expires=NULL,"
                    " updated_at=?, eta_s=NULL, stage='re-queued: worker lost' WHERE id=?",
                    (now, row["id"]))
                lines.append((row["id"], f"re-queued: {lost} (attempt {row['attempts']} of "
                                         f"{self.max_attempts}); it will be retried"))
        return lines

    def expire_owner(self, owner: str) -> None:
        """End the leases of a worker known to be dead, so its job re-queues now."""
        with self._transaction() as db:
            db.execute("UPDATE jobs SET lease_expires=0 WHERE state='running' AND lease_owner=?",
                       (owner,))
            lines = self._requeue_expired(db)
        self._log_all(lines)

    def claim(self, owner: str, lease_s: float, kinds: list[str] | None = None) -> dict | None:
        """Atomically take the oldest queued job (re-queuing expired leases first)."""
        now = time.time()
        with self._connect() as db:  # cheap read first: idle workers take no write lock
            if db.execute("SELECT 1 FROM jobs WHERE state='queued' OR (state='running' AND"
                          " lease_expires < ?) LIMIT 1", (now,)).fetchone() is None:
                return None
        with self._transaction() as db:
            lines = self._requeue_expired(db)
            sql, args = "SELECT id FROM jobs WHERE state='queued'", []
            if kinds is not None:
                sql += f" AND kind IN ({','.join('?' * len(kinds))})"
                args.extend(kinds)
            row = db.execute(sql + " ORDER BY created_at, rowid LIMIT 1", args).fetchone()
            if row is not None:
                db.execute(
                    "UPDATE jobs SET state='running', lease_owner=?, lease_expires=?,"
                    " heartbeat_at=?, attempts=attempts+1, started_at=COALESCE(started_at, ?),"
                    " attempt_started=?, updated_at=?, stage='starting', eta_s=NULL WHERE id=?",
                    (owner, now + lease_s, now, now, now, now, row["id"]))
        self._log_all(lines)
        if row is None:
            return None
        job = self.get(row["id"])
        self.log(job["id"], f"running: claimed by worker {owner} (attempt {job['attempts']} "
                            f"of {self.max_attempts})")
        return job

    def heartbeat(self, job_id: str, owner: str, lease_s: float, progress: float | None = None,
                  stage: str | None = None, eta_s: float | None = None) -> dict:
        """Renew a lease and record progress.

        Returns ``{"owned": bool, "cancel": bool}``: ``owned`` is False when the
        lease was lost (the job went to another worker or was ended).
        """
        now = time.time()
        with self._transaction() as db:
            row = db.execute(
                "SELECT state, lease_owner, cancel_requested FROM jobs WHERE id=?", (job_id,)
            ).fetchone()
            if row is None or row["state"] != "running" or row["lease_owner"] != owner:
                return {"owned": False, "cancel": bool(row and row["cancel_requested"])}
            sets = ["lease_expires=?", "heartbeat_at=?", "updated_at=?"]
            args: list[Any] = [now + lease_s, now, now]
            if progress is not None:
                sets.append("progress=?")
                args.append(min(1.0, max(0.0, float(progress))))
            if stage is not None:
                sets.append("stage=?")
                args.append(str(stage)[:200])
            sets.append("eta_s=?")
            args.append(eta_s if eta_s is None or math.isfinite(eta_s) else None)
            db.execute(f"UPDATE jobs SET {', '.join(sets)} WHERE id=?", (*args, job_id))
            return {"owned": True, "cancel": bool(row["cancel_requested"])}

    def _end(self, job_id: str, owner: str | None, state: str, **fields: Any) -> bool:
        now = time.time()
        sets = ["state=?", "lease_owner=NULL", "lease_expires=NULL", "finished_at=?",
                "updated_at=?", "eta_s=NULL"]
        args: list[Any] = [state, now, now]
        for name, value in fields.items():
            sets.append(f"{name}=?")
            args.append(value)
        sql = f"UPDATE jobs SET {', '.join(sets)} WHERE id=? AND state='running'"
        args.append(job_id)
        if owner is not None:
            sql += " AND lease_owner=?"
            args.append(owner)
        with self._transaction() as db:
            return db.execute(sql, args).rowcount == 1

    def finish(self, job_id: str, owner: str, result: dict) -> bool:
        """Mark done with its summary; False if the lease was lost meanwhile."""
        ok = self._end(job_id, owner, "done", result=dumps(result), progress=1.0,
                       stage="done", error=None)
        if ok:
            self.log(job_id, "done")
        return ok

    def fail(self, job_id: str, owner: str, error: str) -> bool:
        """Mark failed with an error message; False if the lease was lost."""
        ok = self._end(job_id, owner, "failed", error=str(error)[:4000], stage="failed")
        if ok:
            self.log(job_id, f"failed: {error}")
        return ok

    def mark_cancelled(self, job_id: str, owner: str | None = None) -> bool:
        """Mark a running job cancelled (the worker stopped or was stopped)."""
        ok = self._end(job_id, owner, "cancelled", stage="cancelled")
        if ok:
            self.log(job_id, "cancelled")
        return ok

    def release(self, job_id: str, owner: str) -> bool:
        """Give a running job back to the queue (worker shutting down); keeps progress."""
        now = time.time()
        with self._transaction() as db:
            row = db.execute("SELECT cancel_requested FROM jobs WHERE id=? AND state='running'"
                             " AND lease_owner=?", (job_id, owner)).fetchone()
            if row is None:
                return False
            if row["cancel_requested"]:
                db.execute("UPDATE jobs SET state='cancelled', lease_owner=NULL,"
                           " lease_expires=NULL, finished_at=?, updated_at=?, stage='cancelled'"
                           " WHERE id=?", (now, now, job_id))
                line = "cancelled (its worker stopped)"
            else:
                db.execute("UPDATE jobs SET state='queued', lease_owner=NULL, lease_expires=NULL,"
                           " attempts=MAX(attempts-1, 0), updated_at=?, eta_s=NULL,"
                           " stage='re-queued: worker stopped' WHERE id=?", (now, job_id))
                line = (f"re-queued: worker {owner} stopped; the job resumes from its "
                        "checkpoint on the next claim")
        self.log(job_id, line)
        return True

    # -- views ------------------------------------------------------------------
    @staticmethod
    def _row(row: sqlite3.Row) -> dict:
        job = dict(row)
        job["spec"] = json.loads(job["spec"])
        job["result"] = json.loads(job["result"]) if job["result"] else None
        job["cancel_requested"] = bool(job["cancel_requested"])
        return job
