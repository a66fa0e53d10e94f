"""Shared helpers: drive the queue in-process (no worker processes)."""

from __future__ import annotations

import threading
from typing import Any

from app.db import Database
from app.services import QueueService
from app.settings import Settings
from app.worker import Analyze, execute
from sepengine.analysis import run_analysis


def work_one(database: Database, settings: Settings, analyze: Analyze = run_analysis,
             worker_id: str = "test-worker") -> tuple[str, str] | None:
    """Claim and execute the oldest queued run here; (run id, outcome) or None if the queue is empty."""
    queue = QueueService(database, settings)
    claim = queue.claim(worker_id)
    if claim is None:
        return None
    return claim.run_id, execute(queue, claim, settings, threading.Event(), analyze)


def work_all(database: Database, settings: Settings, analyze: Analyze = run_analysis) -> list[tuple[str, str]]:
    done = []
    while (item := work_one(database, settings, analyze)) is not None:
        done.append(item)
    return done


def strip_timeseries(result: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in result.items() if k != "timeseries"}
