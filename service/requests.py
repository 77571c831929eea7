"""Request preparation: from a Job's payload to a checked request and the scene to plan.

One path for every form of decide request: a scene graph, a goal and a current graph, or either
of those as an RGB-D frame read by the perception plugin. Limits are checked on the payload's size
before it is copied out of the transport.
"""

from __future__ import annotations

import logging
import time
from typing import TypeVar

from pydantic import BaseModel, ValidationError

from pickgraph.policy.geometry import SceneError
from pickgraph.policy.scene import Scene
from pickgraph.policy.table import table_of
from pickgraph.proto import messages as m
from pickgraph.proto.cell import CellDescription
from pickgraph.proto.codec import base_encoding, decode_request
from pickgraph.proto.codes import ERROR_CODES
from pickgraph.proto.errors import CodedError, ProtocolError, from_validation_error
from pickgraph.proto.frames import FramesPayload, RgbdFrame
from pickgraph.proto.plugins import PerceptionPlugin
from pickgraph.proto.transport import FRAMES_ENCODING, timeout_of_attachment
from pickgraph.service.convert import scene_of, scene_of_goal
from pickgraph.service.jobs import Job

log = logging.getLogger("pickgraph.service")

M = TypeVar("M", bound=BaseModel)


def payload_limit(endpoint: str, encoding: str) -> int:
    """The most bytes a request may have on ``endpoint`` in ``encoding``."""
    if endpoint == "model":
        return m.MAX_MODEL_BYTES
    return m.MAX_FRAMES_BYTES if base_encoding(encoding) == FRAMES_ENCODING else m.MAX_JSON_BYTES


def check_envelope(job: Job) -> None:
    """What is checked on arrival, before any copy: the size, and the deadline in the attachment."""
    limit = payload_limit(job.endpoint, job.encoding)
    if job.size > limit:
        raise ProtocolError("payload_too_large", f"the payload has {job.size} bytes; the limit is {limit}")
    if job.attachment:
        if len(job.attachment) > m.MAX_ATTACHMENT_BYTES:
            raise ProtocolError(
                "invalid_request", f"the attachment exceeds {m.MAX_ATTACHMENT_BYTES} bytes", "attachment"
            )
        try:
            timeout_s = timeout_of_attachment(job.attachment)
        except ValueError as exc:
            raise ProtocolError("invalid_request", f"attachment: {exc}", "attachment") from None
        if timeout_s is not None:
            job.deadline = job.received + timeout_s


def decode(model: type[M], job: Job) -> tuple[M, FramesPayload | None]:
    return decode_request(model, job.read_payload(), job.encoding)


def is_frames(job: Job) -> bool:
    return base_encoding(job.encoding) == FRAMES_ENCODING


class RequestPreparer:
    """Decodes requests and turns them into scenes; runs the perception plugin where frames are given."""

    def __init__(
        self,
        perception: PerceptionPlugin | None,
        perception_name: str | None,
        available: list[str],
        instance: str,
        cell: CellDescription | None = None,
    ):
        self.instance = instance
        self.cell = cell or CellDescription.default()  # frames that name its cameras take their poses
        self.perception = perception
        self.perception_name = perception_name
        self.available = available

    def prepare_decide(self, job: Job) -> None:
        """Fill ``job.request`` and ``job.scene`` (and the parse and perception times)."""
        start = time.perf_counter()
        request, frames = decode(m.DecideRequest, job)
        job.request = request
        job.scene = self._scene(request, frames, job)
        job.parse_ms = job.elapsed_ms(start) - job.perceive_ms

    def perceive(self, job: Job) -> m.PerceiveReply:
        start = time.perf_counter()
        request, frames = decode(m.PerceiveRequest, job)
        decode_ms = job.elapsed_ms(start)
        views = None
        if request.frames is not None:
            graph, views = self._run_plugin_views(frames, request.frames, "frames", job)
        else:
            assert request.frame is not None  # the request's validator gives one of the two
            graph = self._run_plugin(frames, request.frame, "frame", job)
        timings = m.PerceiveTimings(
            queue=(start - job.received) * 1e3,
            decode=decode_ms,
            perceive=job.perceive_ms,
            total=job.elapsed_ms(),
        )
        return m.PerceiveReply(
            scene=graph,
            plugin=self.perception_name or "",
            instance=self.instance,
            request_id=request.request_id,
            timings_ms=timings,
            views=views,
        )

    def _scene(self, request: m.DecideRequest, frames: FramesPayload | None, job: Job) -> Scene:
        edge = self.cell.cube_edge_m  # unless a graph carries its own
        if request.scene is not None:
            return scene_of(request.scene, edge)
        graphs = []
        for field, source in (("goal", request.goal), ("current", request.current)):
            if isinstance(source, m.FrameHeader):
                source = self._run_plugin(frames, source, field, job)
            elif isinstance(source, m.FrameSet):
                source, _ = self._run_plugin_views(frames, source, field, job)
            assert isinstance(source, m.SceneGraph)
            graphs.append(source)
        return scene_of_goal(*graphs, edge=edge)

    def _run_plugin(
        self, frames: FramesPayload | None, header: m.FrameHeader, field: str, job: Job
    ) -> m.SceneGraph:
        if frames is None:
            raise ProtocolError("bad_frame", f"a frame needs the encoding {FRAMES_ENCODING}", field)
        frame = frames.scene_frame(header, field, self.cell)  # what no table scene can be: refused
        if self.perception is None:
            installed = ", ".join(self.available) or "none installed"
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
            log.warning(
                "perception plugin %s returned a bad scene graph", self.perception_name, exc_info=True
            )
            raise ProtocolError(
                "perception_failed", f"the plugin returned a bad scene graph: {error.message}"
            ) from None
        except Exception as exc:
            log.warning("perception plugin %s failed on %s", self.perception_name, field, exc_info=True)
            raise ProtocolError("perception_failed", f"{self.perception_name}: {exc}", field) from None
        finally:
            job.perceive_ms += job.elapsed_ms(start)
        self._check_perceived(graph, field)
        return graph

    def _check_perceived(self, graph: m.SceneGraph, field: str) -> None:
        """What a perception plugin returns is checked like a client's scene graph, and on the cell's
        own table top (the plugin knows the cell): refused with the physical check's code."""
        try:
            scene_of(graph, self.cell.cube_edge_m).validate(
                workspace=table_of(self.cell).workspace, table_z=self.cell.table_z_m
            )
        except SceneError as error:
            message = f"perception plugin {self.perception_name!r} saw an impossible scene: {error.message}"
            raise ProtocolError(error.code, message, field, error.entity) from None

    def _run_plugin_views(
        self, frames: FramesPayload | None, frame_set: m.FrameSet, field: str, job: Job
    ) -> tuple[m.SceneGraph, dict[str, list[str]]]:
        """A FrameSet through the plugin's ``perceive_views`` (named views of one instant -> one
        graph and the views of each entity), for plugins that have it."""
        if frames is None:
            raise ProtocolError("bad_frame", f"frames need the encoding {FRAMES_ENCODING}", field)
        named: list[tuple[str, RgbdFrame]] = []
        for k, header in enumerate(frame_set.frames):
            where = f"{field}.frames.{k}"
            name = header.camera_name or where
            if any(name == other for other, _ in named):  # one wrist camera at several poses
                name = f"{name}@{k}"
            named.append((name, frames.scene_frame(header, where, self.cell)))
        if self.perception is None:
            raise ProtocolError("no_perception_plugin", "this instance has no perception plugin", field)
        fuse = getattr(self.perception, "perceive_views", None)
        if fuse is None:
            message = f"perception plugin {self.perception_name!r} cannot fuse frames: send one at a time"
            raise ProtocolError("perception_failed", message, field)
        start = time.perf_counter()
        try:
            graph, views = fuse(named)
        except Exception as exc:
            if isinstance(exc, CodedError) and exc.code in ERROR_CODES:  # e.g. views_disagree: the frames
                raise ProtocolError(exc.code, str(exc), field) from None
            log.warning("perception plugin %s failed on %s", self.perception_name, field, exc_info=True)
            raise ProtocolError("perception_failed", f"{self.perception_name}: {exc}", field) from None
        finally:
            job.perceive_ms += job.elapsed_ms(start)
        checked = m.SceneGraph.model_validate(graph)
        self._check_perceived(checked, field)
        return checked, views
