"""A typed Python client for the sepengine service (httpx), for mission-design pipelines.

    from sepengine.client import Client
    with Client("http://127.0.0.1:8000") as c:
        run = c.submit(case=my_case, analysis={"method": "fosm"}, wait=True)
        print(run["result"]["statistics"]["relative_velocity_m_s"])   # the JSON, by key
        rep = report(run)                                               # the same, typed
        print(rep.statistics["relative_velocity_m_s"].upper, rep.statistics["relative_velocity_m_s"].fosm_reliable)

Runs are returned as ``RunResource`` (a TypedDict of the API's ``RunOut``: item access, typed for
a type checker); ``report(run)`` / ``Client.get_report(id)`` give the result as the typed
``sepengine.report`` model (``NominalReport``, ``FosmReport`` or ``MonteCarloReport``).

Errors: :class:`ApiError` carries the server's RFC 9457 problem (status, title, detail, the field
errors); :class:`Unreachable` means no server answered.  ``submit(..., wait=True)`` polls with
exponential backoff and, on a terminal, can draw a progress bar.
"""

from __future__ import annotations

import sys
import time
import uuid
from collections.abc import Callable, Collection, Iterator
from typing import Any, TypedDict, cast

import httpx

from .case import SeparationCase
from .report import DesignReport, FosmReport, MonteCarloReport, NominalReport, parse_report

TERMINAL = frozenset({"succeeded", "failed", "cancelled"})
#: A study's terminal statuses (``partial``: some points succeeded, some did not).
STUDY_TERMINAL = frozenset({"succeeded", "failed", "partial", "cancelled"})


class RunError(TypedDict):
    code: str
    message: str


class RunResource(TypedDict, total=False):
    """A run as the API returns it (``RunOut`` in openapi/openapi.json); ``result`` is the
    document ``report.AnalysisReport`` describes (``report(run)`` parses it)."""

    id: str
    case_id: str
    method: str
    status: str
    progress: float
    attempts: int
    cancel_requested: bool
    created_at: str
    started_at: str | None
    finished_at: str | None
    max_body_rate_deg_s: float | None
    relative_velocity_m_s: float | None
    relative_distance_m: float | None
    gap_m: float | None
    analysis: dict[str, Any]
    error: RunError | None
    result: dict[str, Any] | None
    designed_case_id: str | None  # a succeeded design run's new case version


Report = NominalReport | FosmReport | MonteCarloReport | DesignReport


def report(run: RunResource | dict[str, Any]) -> Report | None:
    """The run's result as the typed report, None while the run has none."""
    result = run.get("result")
    return parse_report(result) if result else None


class ApiError(Exception):
    """The server refused or failed a request; ``problem`` is its problem+json body."""

    def __init__(self, status: int, problem: dict[str, Any]):
        self.status = status
        self.problem = problem
        detail = problem.get("detail") or problem.get("title") or "error"
        fields = "; ".join(f"{e.get('field')}: {e.get('reason')}" for e in problem.get("errors", []) or [])
        super().__init__(f"HTTP {status}: {detail}" + (f" ({fields})" if fields else ""))


class Unreachable(Exception):
    """No server answered at the base URL."""


class RunTimeout(Exception):
    """``wait`` gave up before the run reached a terminal status."""


def _case_json(case: SeparationCase | dict[str, Any]) -> dict[str, Any]:
    return case.model_dump(mode="json") if isinstance(case, SeparationCase) else case


class Client:
    """One service at ``base_url``; pass ``api_key`` where the service requires keys."""

    def __init__(self, base_url: str = "http://127.0.0.1:8000", *, api_key: str | None = None,
                 timeout_s: float = 30.0, transport: httpx.BaseTransport | None = None):
        headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
        self._http = httpx.Client(base_url=base_url.rstrip("/"), headers=headers, timeout=timeout_s,
                                  transport=transport)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _request(self, method: str, url: str, **kw: Any) -> httpx.Response:
        try:
            r = self._http.request(method, url, **kw)
        except httpx.TransportError as exc:
            raise Unreachable(f"{self._http.base_url}: {exc}") from exc
        if r.status_code >= 400:
            try:
                problem = r.json()
            except ValueError:
                problem = {"title": r.reason_phrase, "detail": r.text[:500]}
            raise ApiError(r.status_code, problem if isinstance(problem, dict) else {"detail": str(problem)})
        return r

    # --- health
    def health(self) -> dict[str, Any]:
        return self._request("GET", "/healthz").json()

    def ready(self) -> dict[str, Any]:
        return self._request("GET", "/readyz").json()

    # --- cases
    def push_case(self, case: SeparationCase | dict[str, Any], parent_id: str | None = None,
                  labels: dict[str, str] | None = None) -> dict[str, Any]:
        """Store a case (with ``labels``, if given); returns the stored case resource (with its id)."""
        params = {"parent_id": parent_id} if parent_id else None
        body = _case_json(case)
        if labels:
            body = {**body, "labels": dict(labels)}
        return self._request("POST", "/v1/cases", json=body, params=params).json()

    def create_case(self, case: SeparationCase | dict[str, Any], parent_id: str | None = None,
                    labels: dict[str, str] | None = None) -> dict[str, Any]:
        """``push_case`` by its resource's name."""
        return self.push_case(case, parent_id, labels)

    def get_case(self, case_id: str) -> dict[str, Any]:
        return self._request("GET", f"/v1/cases/{case_id}").json()

    def list_cases(self, limit: int = 50, cursor: str | None = None,
                   labels: dict[str, str] | None = None) -> dict[str, Any]:
        """One page of cases; ``labels``: only cases carrying every one of them."""
        params: dict[str, Any] = {"limit": limit, **_label_params(labels)}
        if cursor:
            params["cursor"] = cursor
        return self._request("GET", "/v1/cases", params=params).json()

    # --- runs
    def submit(self, *, case: SeparationCase | dict[str, Any] | None = None, case_id: str | None = None,
               analysis: dict[str, Any] | None = None, idempotency_key: str | None = None, wait: bool = False,
               timeout_s: float = 3600.0, progress: bool | Callable[[dict[str, Any]], None] = False,
               labels: dict[str, str] | None = None, callback_url: str | None = None) -> RunResource:
        """Submit a run of a stored (``case_id``) or inline (``case``) case, with ``labels`` and a
        completion webhook (``callback_url``) if given.

        An idempotency key is always sent (a fresh one unless given), so a retried submission
        never creates a second run.  With ``wait`` the call returns the terminal run."""
        body: dict[str, Any] = {"analysis": analysis or {}}
        if labels:
            body["labels"] = dict(labels)
        if callback_url is not None:
            body["callback_url"] = callback_url
        if case is not None:
            body["case"] = _case_json(case)
        if case_id is not None:
            body["case_id"] = case_id
        key = idempotency_key or uuid.uuid4().hex
        run: RunResource = self._request("POST", "/v1/runs", json=body, headers={"Idempotency-Key": key}).json()
        return self.wait(run["id"], timeout_s=timeout_s, progress=progress) if wait else run

    def get_run(self, run_id: str) -> RunResource:
        return self._request("GET", f"/v1/runs/{run_id}").json()

    def get_report(self, run_id: str) -> Report | None:
        """The run's result, typed (``report``); None while it has none."""
        return report(self.get_run(run_id))

    def wait(self, run_id: str, *, timeout_s: float = 3600.0,
             progress: bool | Callable[[dict[str, Any]], None] = False) -> RunResource:
        """Poll until the run is terminal (backoff 0.1 s doubling to 2 s)."""
        return cast(RunResource, _poll(lambda: cast(dict[str, Any], self.get_run(run_id)), TERMINAL,
                                       f"run {run_id}", timeout_s, progress))

    def list_runs(self, *, labels: dict[str, str] | None = None, **filters: Any) -> dict[str, Any]:
        """One page of runs; filters as in ``GET /v1/runs`` (status, method, case_id, limit, cursor,
        max_body_rate_deg_s_gt, ...); ``labels``: only runs carrying every one of them."""
        params = {k: v for k, v in filters.items() if v is not None}
        return self._request("GET", "/v1/runs", params={**params, **_label_params(labels)}).json()

    def webhook(self, run_id: str) -> dict[str, Any]:
        """The run's completion webhook: its state and every delivery attempt."""
        return self._request("GET", f"/v1/runs/{run_id}/webhook").json()

    def iter_runs(self, **filters: Any) -> Iterator[dict[str, Any]]:
        """Every run matching the filters, following the cursor."""
        cursor = None
        while True:
            page = self.list_runs(**filters, cursor=cursor)
            yield from page["items"]
            cursor = page.get("next_cursor")
            if not cursor:
                return

    def cancel(self, run_id: str) -> RunResource:
        return self._request("POST", f"/v1/runs/{run_id}/cancel").json()

    def timeseries(self, run_id: str, fmt: str = "json") -> dict[str, list[float]] | str:
        r = self._request("GET", f"/v1/runs/{run_id}/timeseries", params={"format": fmt})
        return r.json() if fmt == "json" else r.text

    def compare(self, run_ids: list[str]) -> dict[str, Any]:
        return self._request("GET", "/v1/compare", params=[("run_id", i) for i in run_ids]).json()


    # --- studies (issue 16 item 2): each point is a run of the study's case version
    def submit_study(self, study: dict[str, Any] | Any, *, case: SeparationCase | dict[str, Any] | None = None,
                     case_id: str | None = None, idempotency_key: str | None = None, wait: bool = False,
                     timeout_s: float = 3600.0, progress: bool | Callable[[dict[str, Any]], None] = False,
                     labels: dict[str, str] | None = None, callback_url: str | None = None) -> dict[str, Any]:
        """Submit a study (a ``sepengine.study.StudySpec`` or its JSON) of a stored (``case_id``)
        or inline (``case``) case; an idempotency key is always sent, as for ``submit``.  With
        ``wait`` the call returns the terminal study (``wait_study``)."""
        spec = study.model_dump(mode="json") if hasattr(study, "model_dump") else dict(study)
        body: dict[str, Any] = {"study": spec}
        if labels:
            body["labels"] = dict(labels)
        if callback_url is not None:
            body["callback_url"] = callback_url
        if case is not None:
            body["case"] = _case_json(case)
        if case_id is not None:
            body["case_id"] = case_id
        key = idempotency_key or uuid.uuid4().hex
        out: dict[str, Any] = self._request("POST", "/v1/studies", json=body, headers={"Idempotency-Key": key}).json()
        return self.wait_study(out["id"], timeout_s=timeout_s, progress=progress) if wait else out

    def get_study(self, study_id: str) -> dict[str, Any]:
        """The study: status, progress and every point (values, run id, status, verdicts)."""
        return self._request("GET", f"/v1/studies/{study_id}").json()

    def wait_study(self, study_id: str, *, timeout_s: float = 3600.0,
                   progress: bool | Callable[[dict[str, Any]], None] = False) -> dict[str, Any]:
        """Poll until the study is terminal (succeeded, failed, partial, cancelled)."""
        return _poll(lambda: self.get_study(study_id), STUDY_TERMINAL, f"study {study_id}", timeout_s, progress)

    def list_studies(self, *, labels: dict[str, str] | None = None, **filters: Any) -> dict[str, Any]:
        """One page of studies; filters as in ``GET /v1/studies`` (status, case_id, sort, limit, cursor)."""
        params = {k: v for k, v in filters.items() if v is not None}
        return self._request("GET", "/v1/studies", params={**params, **_label_params(labels)}).json()

    def cancel_study(self, study_id: str) -> dict[str, Any]:
        """Cancel every point not yet ended; the study is cancelled once its last point ends."""
        return self._request("POST", f"/v1/studies/{study_id}/cancel").json()

    def study_table(self, study_id: str, fmt: str = "json") -> dict[str, Any] | str | bytes:
        """The study's table: ``json`` ({columns, rows, best, summary}), ``csv`` (text) or
        ``parquet`` (bytes; the server needs pyarrow)."""
        if fmt == "json":
            return self._request("GET", f"/v1/studies/{study_id}/table").json()
        r = self._request("GET", f"/v1/studies/{study_id}/table.{fmt}")
        return r.text if fmt == "csv" else r.content

    def study_plot(self, study_id: str, name: str = "feasibility", fmt: str = "png") -> bytes:
        """A study plot: ``feasibility`` or ``response.<output>`` (PNG or SVG bytes)."""
        return self._request("GET", f"/v1/studies/{study_id}/plots/{name}.{fmt}").content


def _label_params(labels: dict[str, str] | None) -> dict[str, list[str]]:
    """``{"mission": "x"}`` -> the ``label=mission:x`` query parameters of a list."""
    return {"label": [f"{k}:{v}" for k, v in labels.items()]} if labels else {}


def _poll(fetch: Callable[[], dict[str, Any]], terminal: Collection[str], what: str, timeout_s: float,
          progress: bool | Callable[[dict[str, Any]], None]) -> dict[str, Any]:
    """Fetch until the resource's status is terminal, backing off 0.1 s -> 2 s (runs and studies)."""
    draw = _terminal_bar if progress is True else (progress or None)
    deadline = time.monotonic() + timeout_s
    delay = 0.1
    while True:
        r = fetch()
        if draw:
            draw(r)
        if r["status"] in terminal:
            if progress is True:
                _terminal_bar(None)
            return r
        if time.monotonic() > deadline:
            raise RunTimeout(f"{what} still {r['status']} after {timeout_s} s")
        time.sleep(delay)
        delay = min(2.0, delay * 2.0)


def _terminal_bar(run: dict[str, Any] | None) -> None:
    if not sys.stderr.isatty():
        return
    if run is None:
        sys.stderr.write("\n")
        return
    frac = float(run.get("progress") or 0.0)
    n = int(40 * frac)
    sys.stderr.write(f"\r{run['status']:10s} [{'#' * n}{'.' * (40 - n)}] {100 * frac:5.1f}%")
    sys.stderr.flush()
