"""A transient database error during a progress checkpoint must not fail the user's run.

The worker's progress callback (``app.worker._Execution.progress``) reads the cancel flag at the
first checkpoint (``RunQueue.look``) and later writes heartbeats through
``RunQueue.heartbeat``; this test was written when ``_Execution._beat`` caught only ``LeaseLost``.  A dropped connection
(PostgreSQL restart or failover, a network blip, a SQLite write lock held past busy_timeout) raises
``sqlalchemy.exc.OperationalError`` there instead, which propagates out of the engine and is caught
by ``execute``'s generic ``except Exception``: the run is published as ``failed`` /
``engine_error: OperationalError ...`` — permanently, although the computation was fine and the
lease (renewed three times per period) had not been lost.  The same exception in the lease thread
(``keep_lease``) ends that thread silently, so the lease is no longer renewed and the run is
reaped and recomputed later.

Driven in-process with a fault injected into one heartbeat (a real process cannot be made to see
exactly one failed write deterministically); the database is real, on both backends.
"""

from __future__ import annotations

import threading

from sqlalchemy.exc import OperationalError

from app.db import Database
from app.repositories import Claim, RunRepository
from app.run_queue import RunQueue
from app.schemas import RunCreate
from app.services import RunService
from app.settings import Settings
from app.worker import execute
from sepengine.analysis import AnalysisSpec
from sepengine.examples import jeyakumar2006


class FlakyQueue(RunQueue):
    """A queue whose first checkpoint question fails the way a dropped connection does: the read
    of the cancel flag at the engine's first checkpoint (``look``) or, in a run long enough for
    one, a progress heartbeat."""

    failed_once = False

    def _fail_once(self, statement: str) -> None:
        if not self.failed_once:
            self.failed_once = True
            raise OperationalError(statement, {}, Exception("server closed the connection unexpectedly"))

    def look(self, claim: Claim) -> bool:
        self._fail_once("SELECT runs.cancel_requested FROM runs ...")
        return super().look(claim)

    def heartbeat(self, claim: Claim, progress: float | None = None) -> bool:
        if progress is not None:
            self._fail_once("UPDATE runs SET lease_expires_at=...")
        return super().heartbeat(claim, progress)


def test_one_failed_heartbeat_does_not_fail_the_run(db_url: str, db: Database) -> None:
    settings = Settings(database_url=db_url, workers=0, lease_seconds=30.0)
    case = jeyakumar2006().model_copy(deep=True)
    case.integration.step = 0.1
    spec = AnalysisSpec(method="montecarlo", samples=2000, seed=1)
    run = RunService(db, settings).submit(RunCreate(case=case, analysis=spec))[0]
    queue = FlakyQueue(db, settings)
    claim = queue.claim("flaky-worker")
    assert claim is not None and claim.run_id == run.id
    outcome = execute(queue, claim, settings, threading.Event())
    assert queue.failed_once, "the fault was never injected: the engine made no checkpoint call"
    with db.read() as s:
        stored = RunRepository(s).get(run.id)
        assert stored is not None
        status, error = stored.status, stored.error
    # Wanted: the missed beat is logged and skipped (the lease has two more beats of slack; if
    # the database stays away the lease expires and the reaper requeues the run, as for a crash).
    assert (outcome, status) == ("succeeded", "succeeded"), error
