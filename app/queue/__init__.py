"""The job queue's lifecycle, once for every job kind.

* ``rules``     - lease, reap and outcome rules as pure functions (no database, no clock);
* ``port``      - the narrow interface the worker loop uses (``JobQueue``, ``WorkerRegistry``),
                  the outcomes it publishes and ``JobKind`` (a queue + its work + its words);
* ``execution`` - the one execution path: lease thread, checkpoints, the stop ladder, the loop's step;
* ``memory``    - an in-memory queue behind the same port, for unit tests of the loop.

The database-backed kinds use this package: runs (``app.run_queue``) and Monte Carlo shards
(``app.shard_service``), with their SQL in ``app.repositories`` and ``app.shard_repository``.
A new job kind is a ``JobQueue`` implementation (its SQL in a repository, its rules taken from
``rules``), a work function, and one ``JobKind`` in the worker's list (``app.worker.job_kinds``).
"""

from .port import Cancel, Checkpoint, Done, JobKind, JobQueue, LeaseLost, Outcome, ReapReport, WorkerRegistry
from .rules import Failure

__all__ = ["Cancel", "Checkpoint", "Done", "Failure", "JobKind", "JobQueue", "LeaseLost", "Outcome", "ReapReport",
           "WorkerRegistry"]
