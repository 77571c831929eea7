"""The planner service: zenoh queryables in front of a Planner and an optional perception plugin.

Threads: zenoh delivers queries to callbacks that only enqueue them (bounded queues: a full one is
answered ``overloaded`` at once, never a hang). One decide worker drains its queue into batches and
runs one ``decide_batch`` per batch; one perception worker decodes frames and runs the plugin,
then hands decide requests on to the decide queue. ``info`` is answered from the callback.
"""

from __future__ import annotations

import json
import logging
import queue
import tempfile
import threading
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import zenoh
from pydantic import BaseModel, ValidationError

from pickgraph import __version__
from pickgraph.plugins import registry
from pickgraph.policy import checkpoint
from pickgraph.policy.planner import Decision, Planner
from pickgraph.policy.scene import Scene, SceneError
from pickgraph.proto import messages as m
from pickgraph.proto.codec import base_encoding, decode_request
from pickgraph.proto.errors import ProtocolError, from_validation_error
from pickgraph.proto.frames import FramesPayload
from pickgraph.proto.plugins import PerceptionPlugin
from pickgraph.proto.transport import ENDPOINTS, FRAMES_ENCODING, JSON_ENCODING, SHARED_ENDPOINTS
from pickgraph.service.convert import reply_of, scene_of, scene_of_goal
from pickgraph.service.settings import ServiceSettings
from pickgraph.service.stats import ServiceStats

log = logging.getLogger("pickgraph.service")

_POLL_S = 0.05
"""How often idle workers look at the stop flag (a get() wakes at once when work arrives)."""
_JSON = zenoh.Encoding(JSON_ENCODING)


@dataclass
class _Job:
    """One query on its way through the service."""

    query: zenoh.Query
    endpoint: str
    received: float
    scene: Scene | None = None
    request: m.DecideRequest | None = None
    parse_ms: float = 0.0
    perceive_ms: float = 0.0
    prepared_ms: float = 0.0
    """Time in the perception worker before the decide queue (frames requests only)."""
    answered: bool = False

    def elapsed_ms(self, since: float | None = None) -> float:
        return (time.perf_counter() - (self.received if since is None else since)) * 1e3

    def payload(self) -> bytes:
        return self.query.payload.to_bytes() if self.query.payload is not None else b""

    def encoding(self) -> str:
        return str(self.query.encoding)


class PlannerService:
    """One instance of the service; ``with PlannerService(...) as service:`` serves until the block ends."""

    def __init__(
        self,
        planner: Planner,
        settings: ServiceSettings | None = None,
        perception: PerceptionPlugin | None = None,
        perception_name: str | None = None,
    ):
        self.planner = planner
        self.settings = settings or ServiceSettings()
        self.perception = perception
        self.perception_name = perception_name or (type(perception).__name__ if perception else None)
        self.stats = ServiceStats()
        self._decide_queue: queue.Queue[_Job] = queue.Queue(self.settings.queue_size)
        self._perceive_queue: queue.Queue[_Job] = queue.Queue(self.settings.perceive_queue_size)
        self._stopping = threading.Event()
        self._last_batch = 1
        self._session: zenoh.Session | None = None
        self._declared: list[Any] = []
        self._workers: list[threading.Thread] = []
        self._started = 0.0
        self._available = registry.available("perception")
        self._loading = threading.Lock()
        """Held while a pushed model loads: one roll-out step at a time."""

    # Lifecycle ------------------------------------------------------------------------------------

    def start(self) -> PlannerService:
        settings, keys = self.settings, self.settings.keys
        self._session = zenoh.open(settings.zenoh_config_object())
        self._started = time.monotonic()
        try:
            self._workers = [
                threading.Thread(target=self._decide_loop, name="pickgraph-decide", daemon=True),
                threading.Thread(target=self._perceive_loop, name="pickgraph-perceive", daemon=True),
            ]
            for worker in self._workers:
                worker.start()
            handlers = {
                "decide": self._on_decide,
                "perceive": self._on_perceive,
                "info": self._on_info,
                "model": self._on_model,
            }
            for endpoint, handler in handlers.items():
                self._declare(keys.instance(settings.instance, endpoint), handler)
                if endpoint in SHARED_ENDPOINTS:
                    self._declare(keys.shared(endpoint), handler)
            # Last: a client that sees the token finds every queryable already there.
            self._declared.append(self._session.liveliness().declare_token(keys.alive(settings.instance)))
        except BaseException:
            self.close()
            raise
        return self

    def _declare(self, key: str, handler: Any) -> None:
        assert self._session is not None
        self._declared.append(self._session.declare_queryable(key, handler, complete=True))

    def close(self) -> None:
        """Stop answering: undeclare, finish the batch in hand, refuse what is queued, close the session."""
        if self._session is None:
            return
        self._stopping.set()
        for declared in reversed(self._declared):
            try:
                declared.undeclare()
            except Exception:  # already gone with a closing session
                log.debug("undeclare failed", exc_info=True)
        self._declared.clear()
        for worker in self._workers:
            worker.join(timeout=1.0)
        for pending in (self._decide_queue, self._perceive_queue):
            while True:
                try:
                    job = pending.get_nowait()
                except queue.Empty:
                    break
                self._fail(job, ProtocolError("shutting_down", "the instance is shutting down; retry"))
        self._session.close()
        self._session = None

    def __enter__(self) -> PlannerService:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def session(self) -> zenoh.Session:
        assert self._session is not None, "the service is not started"
        return self._session

    # Zenoh callbacks: enqueue only ----------------------------------------------------------------

    def _enqueue(self, target: queue.Queue[_Job], job: _Job) -> None:
        try:
            target.put_nowait(job)
        except queue.Full:
            self._fail(
                job, ProtocolError("overloaded", f"{job.endpoint} queue is full; retry later or elsewhere")
            )

    def _on_decide(self, query: zenoh.Query) -> None:
        job = _Job(query, "decide", time.perf_counter())
        self.stats.received("decide")
        frames = base_encoding(job.encoding()) == FRAMES_ENCODING
        self._enqueue(self._perceive_queue if frames else self._decide_queue, job)

    def _on_perceive(self, query: zenoh.Query) -> None:
        self.stats.received("perceive")
        self._enqueue(self._perceive_queue, _Job(query, "perceive", time.perf_counter()))

    def _on_info(self, query: zenoh.Query) -> None:
        job = _Job(query, "info", time.perf_counter())
        self.stats.received("info")
        try:
            self._send(job, self.info())
        except Exception as exc:
            log.exception("info failed")
            self._fail(job, ProtocolError("internal", f"info failed: {exc}"))

    def _on_model(self, query: zenoh.Query) -> None:
        job = _Job(query, "model", time.perf_counter())
        self.stats.received("model")
        if not self.settings.accept_models:
            message = "this instance does not take models over zenoh (start it with --accept-models)"
            self._fail(job, ProtocolError("not_accepted", message))
        elif not self._loading.acquire(blocking=False):
            self._fail(job, ProtocolError("overloaded", "another model is loading; retry"))
        else:  # loading takes ~0.1 s: not on zenoh's thread
            threading.Thread(
                target=self._load_model, args=(job,), name="pickgraph-model", daemon=True
            ).start()

    def _load_model(self, job: _Job) -> None:
        """Check and load a pushed model, then swap it in: the batch in hand finishes on the old one."""
        try:
            start = time.perf_counter()
            push, data = decode_request(m.ModelPush, job.payload(), job.encoding())
            if data is None:
                raise ProtocolError("bad_model", f"a model push needs the encoding {FRAMES_ENCODING}")
            with tempfile.TemporaryDirectory() as scratch:
                weights = Path(scratch) / "model.safetensors"
                weights.write_bytes(data.blob(push.weights, "weights"))
                weights.with_suffix(".json").write_text(json.dumps(push.card))
                try:
                    planner = Planner.load(weights, guard=self.planner.guard, threads=self.settings.threads)
                except checkpoint.ModelFileError as exc:
                    raise ProtocolError("bad_model", str(exc).replace(str(weights), weights.name)) from None
            previous, self.planner = self.planner, planner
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
            log.exception("model push failed")
            self._fail(job, ProtocolError("internal", f"model push failed: {exc}"))
        finally:
            self._loading.release()

    # Replies ----------------------------------------------------------------------------------------

    # Statistics are counted before the reply leaves: a client that asks ``info`` right after its
    # answer must find that answer counted.

    def _send(self, job: _Job, reply: BaseModel) -> None:
        self.stats.answered(job.endpoint, job.elapsed_ms())
        try:
            job.query.reply(job.query.key_expr, reply.model_dump_json().encode(), encoding=_JSON)
        except Exception:  # the querier is gone or the session closing: nobody to tell
            log.debug("reply failed", exc_info=True)
        finally:
            job.query.drop()
            job.answered = True

    def _fail(self, job: _Job, error: ProtocolError) -> None:
        self.stats.answered(job.endpoint, job.elapsed_ms(), error.code)
        try:
            payload = error.reply(self.settings.instance).model_dump_json().encode()
            job.query.reply_err(payload, encoding=_JSON)
        except Exception:
            log.debug("error reply failed", exc_info=True)
        finally:
            job.query.drop()
            job.answered = True

    # Decide -------------------------------------------------------------------------------------------

    def _decide_loop(self) -> None:
        # Torch's thread count and denormal flushing are per OS thread (OpenMP, MXCSR): a fresh thread
        # would run on every core and, beside another busy process, ~100x slower.
        torch.set_num_threads(self.settings.threads)
        torch.set_flush_denormal(True)
        while not self._stopping.is_set():
            try:
                first = self._decide_queue.get(timeout=_POLL_S)
            except queue.Empty:
                continue
            batch = self._gather(first)
            try:
                self._decide_batch(batch)
            except Exception as exc:  # a bug must cost this batch, not the service
                log.exception("decide batch failed")
                for job in batch:
                    if not job.answered:
                        self._fail(job, ProtocolError("internal", f"decide failed: {exc}"))

    def _gather(self, first: _Job) -> list[_Job]:
        """Everything already waiting, up to max_batch; under concurrent load, wait briefly for more.

        A lone client never waits: lingering only starts when this batch or the last one held
        several requests, so sequential latency stays that of one forward pass.
        """
        batch, limit = [first], self.settings.max_batch
        while len(batch) < limit:
            try:
                batch.append(self._decide_queue.get_nowait())
            except queue.Empty:
                break
        if len(batch) < limit and (len(batch) > 1 or self._last_batch > 1):
            deadline = time.perf_counter() + self.settings.batch_wait_ms / 1e3
            while len(batch) < limit and (remaining := deadline - time.perf_counter()) > 0:
                try:
                    batch.append(self._decide_queue.get(timeout=remaining))
                except queue.Empty:
                    break
        self._last_batch = len(batch)
        return batch

    def _parse_decide(self, job: _Job) -> None:
        """Fill ``job.request`` and ``job.scene`` from a JSON decide request."""
        start = time.perf_counter()
        request, _ = decode_request(m.DecideRequest, job.payload(), job.encoding())
        job.request = request
        job.scene = self._scene(request, None, job)
        job.parse_ms = job.elapsed_ms(start)

    def _decide_batch(self, batch: list[_Job]) -> None:
        planner = self.planner  # one model answers the whole batch, even if a roll-out swaps it now
        started = time.perf_counter()
        groups: dict[bool, list[_Job]] = defaultdict(list)
        for job in batch:
            try:
                if job.scene is None:
                    self._parse_decide(job)
            except ProtocolError as error:
                self._fail(job, error)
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
                        batch_size=len(jobs),
                        request_id=job.request.request_id,
                        timings_ms=timings,
                    ),
                )

    def _decide_group(
        self, planner: Planner, jobs: list[_Job], guard: bool
    ) -> tuple[list[_Job], list[Decision]]:
        """One forward pass for the group; the jobs it answered and their decisions.

        decide_batch checks every scene itself: only when one is refused are the scenes checked one
        by one, so that each bad request gets its own error and the good ones still get planned.
        """
        try:
            return jobs, planner.decide_batch([job.scene for job in jobs], guard)  # type: ignore[misc]
        except SceneError:
            valid = []
            for job in jobs:
                try:
                    planner.validate(job.scene)  # type: ignore[arg-type]
                    valid.append(job)
                except SceneError as error:
                    self._fail(job, ProtocolError(error.code, error.message, entity=error.entity))
            decisions = planner.decide_batch([job.scene for job in valid], guard) if valid else []  # type: ignore[misc]
            return valid, decisions

    # Perception -----------------------------------------------------------------------------------------

    def _perceive_loop(self) -> None:
        while not self._stopping.is_set():
            try:
                job = self._perceive_queue.get(timeout=_POLL_S)
            except queue.Empty:
                continue
            try:
                if job.endpoint == "perceive":
                    self._perceive(job)
                else:
                    start = time.perf_counter()
                    self._parse_decide_frames(job)
                    job.prepared_ms = job.elapsed_ms(start)
                    self._enqueue(self._decide_queue, job)
            except ProtocolError as error:
                self._fail(job, error)
            except SceneError as error:
                self._fail(job, ProtocolError(error.code, error.message, entity=error.entity))
            except Exception as exc:
                log.exception("%s failed", job.endpoint)
                self._fail(job, ProtocolError("internal", f"{job.endpoint} failed: {exc}"))

    def _run_plugin(
        self, frames: FramesPayload | None, header: m.FrameHeader, field: str, job: _Job
    ) -> m.SceneGraph:
        if frames is None:
            raise ProtocolError("bad_frame", f"a frame needs the encoding {FRAMES_ENCODING}", field)
        frame = frames.frame(header, field)
        if self.perception is None:
            installed = ", ".join(self._available) or "none installed"
            raise ProtocolError(
                "no_perception_plugin",
                f"this instance has no perception plugin (start it with --perception NAME; {installed})",
                field,
            )
        start = time.perf_counter()
        try:
            graph = self.perception.perceive(frame)
            if not isinstance(graph, m.SceneGraph):
                graph = m.SceneGraph.model_validate(graph)
        except ValidationError as exc:
            error = from_validation_error(exc)
            raise ProtocolError(
                "perception_failed", f"the plugin returned a bad scene graph: {error.message}"
            ) from None
        except Exception as exc:
            raise ProtocolError("perception_failed", f"{self.perception_name}: {exc}", field) from None
        finally:
            job.perceive_ms += job.elapsed_ms(start)
        return graph

    def _scene(self, request: m.DecideRequest, frames: FramesPayload | None, job: _Job) -> Scene:
        if request.scene is not None:
            return scene_of(request.scene)
        graphs = []
        for field, source in (("goal", request.goal), ("current", request.current)):
            if isinstance(source, m.FrameHeader):
                source = self._run_plugin(frames, source, field, job)
            assert isinstance(source, m.SceneGraph)
            graphs.append(source)
        return scene_of_goal(*graphs)

    def _parse_decide_frames(self, job: _Job) -> None:
        start = time.perf_counter()
        request, frames = decode_request(m.DecideRequest, job.payload(), job.encoding())
        job.request = request
        job.scene = self._scene(request, frames, job)
        job.parse_ms = job.elapsed_ms(start) - job.perceive_ms

    def _perceive(self, job: _Job) -> None:
        start = time.perf_counter()
        request, frames = decode_request(m.PerceiveRequest, job.payload(), job.encoding())
        decode_ms = job.elapsed_ms(start)
        graph = self._run_plugin(frames, request.frame, "frame", job)
        timings = m.PerceiveTimings(
            queue=(start - job.received) * 1e3,
            decode=decode_ms,
            perceive=job.perceive_ms,
            total=job.elapsed_ms(),
        )
        reply = m.PerceiveReply(
            scene=graph,
            plugin=self.perception_name or "",
            instance=self.settings.instance,
            request_id=request.request_id,
            timings_ms=timings,
        )
        self._send(job, reply)

    # Info ---------------------------------------------------------------------------------------------

    def info(self) -> m.InfoReply:
        settings, keys = self.settings, self.settings.keys
        endpoint_keys = {f"{e}": keys.instance(settings.instance, e) for e in ENDPOINTS}
        endpoint_keys |= {f"{e}_shared": keys.shared(e) for e in SHARED_ENDPOINTS}
        endpoint_keys["alive"] = keys.alive(settings.instance)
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
            limits={
                "max_entities": m.MAX_ENTITIES,
                "max_json_bytes": m.MAX_JSON_BYTES,
                "max_frames_bytes": m.MAX_FRAMES_BYTES,
                "max_image_side": m.MAX_IMAGE_SIDE,
                "max_image_pixels": m.MAX_IMAGE_PIXELS,
            },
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
