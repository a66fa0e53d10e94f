"""The queue's rules on their own (app.queue.rules): pure functions, no database."""

from __future__ import annotations

import datetime as dt

import pytest
from pydantic import BaseModel, ValidationError

from app.queue import rules

NOW = dt.datetime(2026, 12, 17, 12, 0, tzinfo=dt.UTC)


def test_lease_expiry_is_now_plus_the_lease() -> None:
    assert rules.lease_expiry(NOW, 30.0) == NOW + dt.timedelta(seconds=30)
    assert rules.lease_expiry(NOW, 0.5) == NOW + dt.timedelta(milliseconds=500)


@pytest.mark.parametrize(("attempts", "cancel", "parent_running", "action"), [
    (1, False, True, "requeue"),
    (2, False, True, "fail"),      # claimed max_attempts times: not retried again
    (3, False, True, "fail"),
    (2, True, True, "cancel"),     # a cancel wins over the attempts
    (1, True, True, "cancel"),
    (1, False, False, "cancel"),   # a shard whose run ended
    (5, False, False, "cancel"),
])
def test_reap_action(attempts: int, cancel: bool, parent_running: bool, action: str) -> None:
    assert rules.reap_action(attempts=attempts, max_attempts=2, cancel_requested=cancel,
                             parent_running=parent_running) == action


def test_reaped_values() -> None:
    assert rules.reaped_values("requeue", NOW, attempts=1, max_attempts=2, noun="run") == {
        "status": "queued", "worker_id": None}
    assert rules.reaped_values("cancel", NOW, attempts=1, max_attempts=2, noun="run") == {
        "status": "cancelled", "finished_at": NOW}
    failed = rules.reaped_values("fail", NOW, attempts=2, max_attempts=2, noun="shard")
    assert failed["status"] == "failed" and failed["finished_at"] == NOW
    assert failed["error"]["code"] == "lease_expired"
    assert "this shard" in failed["error"]["message"] and "claimed 2 times (limit 2)" in failed["error"]["message"]


def test_result_outcome_numerical_failure_is_a_failed_job() -> None:
    assert rules.result_outcome({"status": "ok", "metrics": {}}) == rules.ResultOutcome("succeeded")
    assert rules.result_outcome({}) == rules.ResultOutcome("succeeded")  # no status: the engine's ok
    assert rules.result_outcome({"status": "diverged", "reason": "state grew past 1e12"}) == rules.ResultOutcome(
        "failed", {"code": "numerical_failure", "message": "state grew past 1e12"})
    assert rules.result_outcome({"status": "gimbal_lock"}).error == {"code": "numerical_failure",
                                                                     "message": "gimbal_lock"}


def test_exception_outcome() -> None:
    class M(BaseModel):
        x: int

    with pytest.raises(ValidationError) as caught:
        M.model_validate({"x": "no"})
    assert rules.exception_outcome(caught.value).code == "invalid_case"
    missing = rules.exception_outcome(ImportError("no module"), "fosm")
    assert missing.code == "method_unavailable" and "'fosm'" in missing.message
    assert rules.exception_outcome(ValueError("bad")) == rules.Failure("engine_error", "ValueError: bad")
    assert rules.Failure("engine_error", "x").error() == {"code": "engine_error", "message": "x"}


def test_time_limit_names_the_setting_and_the_hint() -> None:
    f = rules.time_limit("shard", 2.5, "e.g. fewer samples")
    assert f.code == "time_limit"
    assert f.message == ("the shard exceeded SEP_MAX_RUN_SECONDS (2.5 s) and was stopped at its next checkpoint; "
                         "ask for less work (e.g. fewer samples)")


@pytest.mark.parametrize(("lost", "timed_out", "cancel", "why"), [
    (True, True, True, "lost"),           # a lost lease publishes nothing, whatever else happened
    (False, True, True, "time_limit"),
    (False, False, True, "cancelled"),
    (False, False, False, "released"),    # only the worker's own stop is left: hand the job back
])
def test_stop_reason(lost: bool, timed_out: bool, cancel: bool, why: str) -> None:
    assert rules.stop_reason(lost=lost, timed_out=timed_out, cancel=cancel) == why


@pytest.mark.parametrize(("cancel", "parent_running", "stop"), [
    (False, True, False), (True, True, True), (False, False, True), (True, False, True)])
def test_should_stop(cancel: bool, parent_running: bool, stop: bool) -> None:
    assert rules.should_stop(cancel_requested=cancel, parent_running=parent_running) is stop
