"""The planner service: a Planner and an optional perception plugin behind a transport.

Layout: service.zenoh_adapter turns queries into service.jobs.Job (no zenoh type goes further);
this module checks each job on arrival (size, deadline), queues it, and answers it from its
workers; service.batching gathers decide jobs into forward passes; service.requests decodes them
into scenes (one path for scene graphs and frames); service.models checks and keeps pushed models.

Threads: zenoh delivers queries to callbacks that only enqueue them (bounded queues: a full one is
answered ``overloaded`` at once, never a hang). One decide worker runs one ``decide_batch`` per
batch; one perception worker decodes frames and runs the plugin, then hands decide requests on to
the decide queue. ``info`` and ``metrics`` are answered from the callback; a model push loads on a
thread of its own and swaps in between two batches. One more thread publishes the instance's load
report (service.load) twice a second, for clients that balance on load.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import defaultdict
from collections.abc import Callable

from pydantic import BaseModel

from pickgraph import __version__
from pickgraph.plugins import registry
from pickgraph.policy.geometry import SceneError
from pickgraph.policy.planner import Decision, Planner
from pickgraph.policy.threads import configure_worker_thread
from pickgraph.proto import messages as m
from pickgraph.proto.cell import CellDescription
from pickgraph.proto.errors import ProtocolError
from pickgraph.proto.plugins import PerceptionPlugin
from pickgraph.proto.transport import ENDPOINTS, METRICS_ENCODING, SHARED_ENDPOINTS
from pickgraph.service import metrics
from pickgraph.service.batching import Batcher
from pickgraph.service.convert import avoid_of, inferred_ids, reply_of
from pickgraph.service.jobs import Job
from pickgraph.service.load import LOAD_INTERVAL_S, BusyMeter, LoadReport
from pickgraph.service.memory import LARGE_PAYLOAD_BYTES, TRIM_INTERVAL_S, release_freed_memory
from pickgraph.service.models import ModelChanges, ModelStore
from pickgraph.service.requests import RequestPreparer, check_envelope, is_frames
from pickgraph.service.settings import ServiceSettings
from pickgraph.service.stats import ServiceStats
from pickgraph.service.zenoh_adapter import ZenohTransport

log = logging.getLogger("pickgraph.service")

_POLL_S = 0.05
"""How often idle workers look at the stop flag (a get() wakes at once when work arrives)."""


def _refusal(exc: Exception) -> ProtocolError | None:
    """The protocol error for a refused request, or None for a bug."""
    if isinstance(exc, ProtocolError):
        return exc
    if isinstance(exc, SceneError):
        return ProtocolError(exc.code, exc.message, entity=exc.entity)
    return None


class PlannerService:
    """One instance of the service; ``with PlannerService(...) as service:`` serves until the block ends."""

    def __init__(
        self,
        planner: Planner,
        settings: ServiceSettings | None = None,
        perception: PerceptionPlugin | None = None,
        perception_name: str | None = None,
        cell: CellDescription | None = None,
    ):
        self.planner = planner
        self.settings = settings or ServiceSettings()
        self.perception_name = perception_name or (type(perception).__name__ if perception else None)
        self.stats = ServiceStats()
        self.load = BusyMeter()
        """The decide worker's busy time, for the load reports."""
        self._available = registry.available("perception")
        self._prepare = RequestPreparer(
            perception, self.perception_name, self._available, self.settings.instance, cell
        )
        self._decide_queue: queue.Queue[Job] = queue.Queue(self.settings.queue_size)
        self._perceive_queue: queue.Queue[Job] = queue.Queue(self.settings.perceive_queue_size)
        self._batcher = Batcher(self._decide_queue, self.settings.max_batch, self.settings.batch_wait_ms)
        self._stopping = threading.Event()
        self._trim_due = threading.Event()
        self._transport: ZenohTransport | None = None
        self._metrics_server: metrics.MetricsServer | None = None
        self._workers: list[threading.Thread] = []
        self._started = 0.0
        self._loading = threading.Lock()
        """Held while a pushed model loads: one roll-out step at a time."""
        store = self.settings.model_store
        self.models = ModelChanges(ModelStore(store) if store else None)

    @property
    def perception(self) -> PerceptionPlugin | None:
        return self._prepare.perception

    # Lifecycle ------------------------------------------------------------------------------------

    def start(self) -> PlannerService:
        self._started = time.monotonic()
        self._workers = [
            threading.Thread(target=self._decide_loop, name="pickgraph-decide", daemon=True),
            threading.Thread(target=self._perceive_loop, name="pickgraph-perceive", daemon=True),
        ]
        for worker in self._workers:
            worker.start()
        try:
            if self.settings.metrics_port is not None:
                self._metrics_server = metrics.MetricsServer(
                    self.settings.metrics_host, self.settings.metrics_port, self.metrics_page
                )
            handlers = {
                "decide": self._on_decide,
                "perceive": self._on_perceive,
                "info": self._on_info,
                "model": self._on_model,
                "metrics": self._on_metrics,
            }
            self._transport = ZenohTransport(self.settings, handlers)
            publish = self._transport.publisher(self.settings.keys.instance(self.settings.instance, "load"))
            reporter = threading.Thread(
                target=self._report_load, args=(publish,), name="pickgraph-load", daemon=True
            )
            reporter.start()
            self._workers.append(reporter)
        except BaseException:
            self.close()
            raise
        return self

    @property
    def metrics_port(self) -> int | None:
        """The port the metrics HTTP server listens on (the real one when started with port 0)."""
        return self._metrics_server.port if self._metrics_server else None

    def close(self) -> None:
        """Stop answering: undeclare, finish the batch in hand, refuse what is queued, close the session."""
        if self._transport is not None:
            self._transport.stop_answering()
        self._stopping.set()
        for worker in self._workers:
            worker.join(timeout=1.0)
        self._workers = []
        for pending in (self._decide_queue, self._perceive_queue):
            while True:
                try:
                    job = pending.get_nowait()
                except queue.Empty:
                    break
                self._fail(job, ProtocolError("shutting_down", "the instance is shutting down; retry"))
        if self._metrics_server is not None:
            self._metrics_server.close()
            self._metrics_server = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def __enter__(self) -> PlannerService:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # Arrival: check and enqueue only (zenoh's callback thread) -------------------------------------

    def _arrived(self, job: Job) -> bool:
        """Count the job and check its envelope; False when it was refused."""
        self.stats.received(job.endpoint)
        try:
            check_envelope(job)
        except ProtocolError as error:
            self._fail(job, error)
            return False
        finally:
            if job.size >= LARGE_PAYLOAD_BYTES:
                self._trim_due.set()  # by the idle decide worker, once the payload is gone
        return True

    def _enqueue(self, target: queue.Queue[Job], job: Job) -> None:
        try:
            target.put_nowait(job)
        except queue.Full:
            self._fail(
                job, ProtocolError("overloaded", f"{job.endpoint} queue is full; retry later or elsewhere")
            )

    def _on_decide(self, job: Job) -> None:
        if self._arrived(job):
            self._enqueue(self._perceive_queue if is_frames(job) else self._decide_queue, job)

    def _on_perceive(self, job: Job) -> None:
        if self._arrived(job):
            self._enqueue(self._perceive_queue, job)

    def _on_info(self, job: Job) -> None:
        if self._arrived(job):
            self._answer(job, self.info)

    def _on_metrics(self, job: Job) -> None:
        if self._arrived(job):
            self.stats.answered(job.endpoint, job.elapsed_ms())
            job.reply(self.metrics_page().encode(), encoding=METRICS_ENCODING)
            job.answered = True

    def _answer(self, job: Job, build: Callable[[], BaseModel]) -> None:
        try:
            self._send(job, build())
        except Exception as exc:
            log.exception("%s failed", job.endpoint)
            self._fail(job, ProtocolError("internal", f"{job.endpoint} failed: {exc}"))

    def _on_model(self, job: Job) -> None:
        if not self._arrived(job):
            return
        if job.key != job.declared_key:  # a wildcard would reach every instance at once
            message = f"models go to one instance at a time, on its own key {job.declared_key}; got {job.key}"
            self._fail(job, ProtocolError("wildcard_key", message, "key"))
        elif not self.settings.accept_models:
            message = "this instance does not take models over zenoh (start it with --accept-models)"
            self._fail(job, ProtocolError("not_accepted", message))
        elif not self._loading.acquire(blocking=False):
            self._fail(job, ProtocolError("overloaded", "another model is loading; retry"))
        else:  # loading takes ~0.1 s: not on zenoh's thread
            threading.Thread(
                target=self._change_model, args=(job,), name="pickgraph-model", daemon=True
            ).start()

    # Replies ----------------------------------------------------------------------------------------

    # Statistics are counted before the reply leaves: a client that asks ``info`` right after its
    # answer must find that answer counted.

    def _send(self, job: Job, reply: BaseModel) -> None:
        elapsed = job.elapsed_ms()
        self.stats.answered(job.endpoint, elapsed)
        if log.isEnabledFor(logging.DEBUG):
            log.debug("%s %s answered in %.2f ms", job.endpoint, job.key, elapsed)
        job.reply(reply.model_dump_json().encode())
        job.answered = True

    def _fail(self, job: Job, error: ProtocolError) -> None:
        elapsed = job.elapsed_ms()
        self.stats.answered(job.endpoint, elapsed, error.code)
        log.info(
            "%s %s refused in %.2f ms: %s: %s%s",
            job.endpoint, job.key, elapsed, error.code, error.message,
            f" [entity {error.entity}]" if error.entity else "",
        )  # fmt: skip
        job.reply(error.reply(self.settings.instance).model_dump_json().encode(), error=True)
        job.answered = True

    # Decide -------------------------------------------------------------------------------------------

    def _decide_loop(self) -> None:
        configure_worker_thread(self.settings.threads)
        last_trim = time.monotonic()
        while not self._stopping.is_set():
            batch = self._batcher.next_batch(_POLL_S)
            if not batch:
                now = time.monotonic()
                if self._trim_due.is_set() or now - last_trim > TRIM_INTERVAL_S:
                    self._trim_due.clear()
                    release_freed_memory()
                    last_trim = now
                continue
            self.load.begin()
            try:
                self._decide_batch(batch)
            except Exception as exc:  # a bug must cost this batch, not the service
                log.exception("decide batch failed")
                for job in batch:
                    if not job.answered:
                        self._fail(job, ProtocolError("internal", f"decide failed: {exc}"))
            finally:
                self.load.end(len(batch))

    def _expired(self, job: Job) -> bool:
        """Refuse a job whose sender stopped waiting: its work would be thrown away."""
        if job.expired():
            self._fail(job, ProtocolError("expired", "the request's deadline passed before it was worked on"))
            return True
        return False

    def _decide_batch(self, batch: list[Job]) -> None:
        planner = self.planner  # one model answers the whole batch, even if a roll-out swaps it now
        started = time.perf_counter()
        groups: dict[bool, list[Job]] = defaultdict(list)
        for job in batch:
            if self._expired(job):
                continue
            try:
                if job.scene is None:
                    self._prepare.prepare_decide(job)
            except (ProtocolError, SceneError) as exc:
                self._fail(job, _refusal(exc))  # type: ignore[arg-type]
                continue
            assert job.request is not None
            guard = job.request.options.guard
            groups[planner.guard if guard is None else guard].append(job)
        ready = sum(len(jobs) for jobs in groups.values())
        if ready:
            self.stats.batch(ready)
        for guard, group in groups.items():
            policy_start = time.perf_counter()
            jobs, decisions = self._decide_group(planner, group, guard)
            policy_ms = (time.perf_counter() - policy_start) * 1e3
            for job, decision in zip(jobs, decisions, strict=True):
                assert job.request is not None
                if decision.refusal is not None:  # e.g. a set-aside with no free spot on the table
                    refusal = decision.refusal
                    self._fail(job, ProtocolError(refusal.code, refusal.message, entity=refusal.entity))
                    continue
                timings = m.DecideTimings(
                    queue=(started - job.received) * 1e3 - job.prepared_ms,
                    parse=job.parse_ms,
                    perceive=job.perceive_ms,
                    policy=policy_ms,
                    total=job.elapsed_ms(),
                )
                self._send(
                    job,
                    reply_of(
                        decision,
                        model_id=planner.model_id,
                        instance=self.settings.instance,
                        scores=job.request.options.scores,
                        set_aside=job.request.options.set_aside,
                        inferred=inferred_ids(job.request),
                        batch_size=len(jobs),
                        request_id=job.request.request_id,
                        timings_ms=timings,
                    ),
                )

    def _decide_group(
        self, planner: Planner, jobs: list[Job], guard: bool
    ) -> tuple[list[Job], list[Decision]]:
        """One forward pass for the group; the jobs it answered and their decisions.

        decide_batch checks every scene itself: only when one is refused are the scenes checked one
        by one, so that each bad request gets its own error and the good ones still get planned.
        """
        try:
            avoid = [avoid_of(job.request.options) for job in jobs]  # type: ignore[union-attr]
            return jobs, planner.decide_batch([job.scene for job in jobs], guard, avoid)  # type: ignore[misc]
        except SceneError:
            valid = []
            for job in jobs:
                try:
                    planner.validate(job.scene)  # type: ignore[arg-type]
                    valid.append(job)
                except SceneError as error:
                    self._fail(job, ProtocolError(error.code, error.message, entity=error.entity))
            avoid = [avoid_of(job.request.options) for job in valid]  # type: ignore[union-attr]
            decisions = planner.decide_batch([job.scene for job in valid], guard, avoid) if valid else []  # type: ignore[misc]
            return valid, decisions

    # Load reports -------------------------------------------------------------------------------------

    def load_report(self) -> LoadReport:
        """How busy this instance is now (what ``least_loaded`` clients read); resets the interval."""
        busy, rate = self.load.take()
        return LoadReport(
            instance=self.settings.instance,
            queued=self._decide_queue.qsize() + self._perceive_queue.qsize(),
            busy=busy,
            decide_per_s=rate,
            interval_ms=LOAD_INTERVAL_S * 1e3,
        )

    def _report_load(self, publish: Callable[[bytes], None]) -> None:
        while not self._stopping.wait(LOAD_INTERVAL_S):
            try:
                publish(self.load_report().model_dump_json().encode())
            except Exception:  # the session is closing: no one to tell
                log.debug("load report failed", exc_info=True)

    # Perception -----------------------------------------------------------------------------------------

    def _perceive_loop(self) -> None:
        while not self._stopping.is_set():
            try:
                job = self._perceive_queue.get(timeout=_POLL_S)
            except queue.Empty:
                continue
            if self._expired(job):
                continue
            try:
                if job.endpoint == "perceive":
                    self._send(job, self._prepare.perceive(job))
                else:
                    start = time.perf_counter()
                    self._prepare.prepare_decide(job)
                    job.prepared_ms = job.elapsed_ms(start)
                    self._enqueue(self._decide_queue, job)
            except Exception as exc:
                error = _refusal(exc)
                if error is None:
                    log.exception("%s failed", job.endpoint)
                    error = ProtocolError("internal", f"{job.endpoint} failed: {exc}")
                self._fail(job, error)

    # Models -------------------------------------------------------------------------------------------

    def _change_model(self, job: Job) -> None:
        """A push (frames: a new model) or a rollback (JSON); the batch in hand finishes on the old model."""
        try:
            start = time.perf_counter()
            previous = self.planner
            change = self.models.pushed if is_frames(job) else self.models.rolled_back
            self.planner = planner = change(previous, job)
            log.warning("model %s replaces %s", planner.model_id, previous.model_id)
            reply = m.ModelReply(
                model_id=planner.model_id,
                previous_model_id=previous.model_id,
                instance=self.settings.instance,
                load_ms=(time.perf_counter() - start) * 1e3,
            )
            self._send(job, reply)
        except ProtocolError as error:
            self._fail(job, error)
        except Exception as exc:
            log.exception("model change failed")
            self._fail(job, ProtocolError("internal", f"model change failed: {exc}"))
        finally:
            self._loading.release()

    # Info and metrics -----------------------------------------------------------------------------------

    def metrics_page(self) -> str:
        return metrics.render(
            self.stats.snapshot(),
            instance=self.settings.instance,
            fleet=self.settings.fleet,
            model_id=self.planner.model_id,
            uptime_s=time.monotonic() - self._started,
        )

    def info(self) -> m.InfoReply:
        settings, keys = self.settings, self.settings.keys
        endpoint_keys = {f"{e}": keys.instance(settings.instance, e) for e in ENDPOINTS}
        endpoint_keys |= {f"{e}_shared": keys.shared(e) for e in SHARED_ENDPOINTS}
        endpoint_keys["alive"] = keys.alive(settings.instance)
        endpoint_keys["load"] = keys.instance(settings.instance, "load")
        return m.InfoReply(
            instance=settings.instance,
            fleet=settings.fleet,
            version=__version__,
            model_id=self.planner.model_id,
            model_card=self.planner.card,
            n_types=self.planner.n_types,
            guard_default=self.planner.guard,
            perception=self.perception_name,
            perception_available=self._available,
            keys=endpoint_keys,
            limits=m.REPORTED_LIMITS,
            batching={
                "max_batch": settings.max_batch,
                "batch_wait_ms": settings.batch_wait_ms,
                "queue_size": settings.queue_size,
            },
            uptime_s=time.monotonic() - self._started,
            requests=dict(self.stats.requests),
            errors=dict(self.stats.errors),
            latency_ms=self.stats.latency(),
            batches=self.stats.batches(),
        )
