"""The ``Episode``'s steps: observe, ask, plan (a refusal avoided and the service asked again),
execute, and the run that repeats them until the goal configuration and reports."""

from __future__ import annotations

import dataclasses
import time
from contextlib import ExitStack
from typing import TYPE_CHECKING

import numpy as np

from pickgraph.episode.ends import EpisodeReport, Stop
from pickgraph.episode.plugin_calls import PluginFailure, guarded
from pickgraph.episode.setup import EpisodeSetUp
from pickgraph.pickable import Unpickable, blocked, short_types, without
from pickgraph.proto import messages as m
from pickgraph.proto.errors import CodedError
from pickgraph.proto.messages import AvoidMove, DecideReply, Pose, SceneGraph
from pickgraph.proto.motion import JointTrajectory, MotionRefusal, MotionRequest
from pickgraph.refusals import picks_refused

if TYPE_CHECKING:
    from pickgraph.proto.frames import RgbdFrame

MAX_REFUSALS_PER_STEP = 8
"""Motions refused in one step before the episode gives up (each refused move is avoided next)."""
MAX_VISITS = 2
"""Steps that may start with the cubes where they are (each within half an edge of one of its type)
before the loop ends: no move can make progress if the moves between bring them back each time."""


@dataclasses.dataclass
class Observation:
    """One step's view of the cell: what the service is asked about (``current``: a scene graph,
    or the fixed camera's frame), the cubes as the client knows them, which the motion keeps clear
    of (``cubes``), and the cubes the goals can use (``kept``: ``cubes`` less those left out)."""

    current: SceneGraph | RgbdFrame
    cubes: SceneGraph
    kept: SceneGraph


class Episode(EpisodeSetUp):
    """One closed-loop episode: the task of ``options`` in its cell (``task``: this one instead of
    the one drawn), through a service of ``planner``; ``say`` gets one line per event, ``judge``
    also scores the network's own pair at each step (the paper's accuracies). ``run()`` raises
    SetUpError before it starts; every other way it ends is in the report."""

    # --- one step -------------------------------------------------------------------------------

    def _observe(self, step: int) -> Observation:
        """The fault of this step, if any; then the cubes as the client knows them."""
        from pickgraph.looking import infer_placed

        o, cell = self.options, self.plugins.cell
        if o.fault and step == o.fault_step:
            moved = guarded("sim", o.cell, o.fault, cell.knock if o.fault == "knock" else cell.drop_next)
            self.say(f"  fault: {o.fault}" + (f" ({', '.join(moved)} moved)" if moved else ""))
        current: SceneGraph | RgbdFrame = guarded("sim", o.cell, "observe", cell.observe)
        assert isinstance(current, SceneGraph)
        if self.judge:
            truth = without(current, self.pickable.left_out(current))
            if not short_types(truth, self.expected):  # else the episode ends needs_help below
                self._judge(truth)
        cubes = current  # as the client knows them: as the cameras see them, with rgbd
        if self.cameras is not None:  # the client knows the cubes only from the pictures
            sight = self._see(self._pictures(goal=False) if o.render else current, self.expected)
            cubes = sight.result.graph
            implied = infer_placed(cubes, self.expected, self.placed, self.edge)
            for cube in implied:
                self.say(f"  inferred: a type-{cube.type} cube at {cube.position} (put there, unseen)")
            cubes = cubes.model_copy(update={"entities": [*cubes.entities, *implied]})
            current = cubes if sight.looked_again or implied else sight.frame
            if self.recorder is not None:
                self.recorder.frame(self._tick(), sight.frame, self._first_camera())
            if self.viewer is not None:
                self.viewer.frame(step, sight.frame, self._first_camera(), sight.result.graph)
        elif self.recorder is not None:  # a bag holds the camera's picture even without --rgbd
            self.recorder.frame(self._tick(), self._ray_cast(current), self._first_camera())
        out = self.pickable.left_out(cubes)
        kept = without(cubes, out)
        self._note_beside(kept)
        if out:
            current = kept  # the motion still keeps clear of them: they are there
            self._leave_out(out, short_types(kept, self.expected))
        return Observation(current, cubes, kept)

    def _ray_cast(self, cubes: SceneGraph) -> RgbdFrame:
        """The first camera's picture of ``cubes``, ray-cast (a fixed camera's; a wrist camera's
        from its survey pose)."""
        from pickgraph.looking import survey_pose
        from pickgraph.plugins.sim.camera import RayCastCamera

        name = self._first_camera()
        link = None if self.description.fixed_cameras() else survey_pose(self.description, name)
        return RayCastCamera.of(self.description, name, link).render(cubes)

    def _first_camera(self) -> str:
        cameras = self.description.fixed_cameras() or self.description.wrist_cameras()
        return cameras[0].name

    def _moves_to_avoid(self, seen: Observation) -> list[AvoidMove]:
        """What the holds and the standing refusals rule out; ends the loop when it goes round."""
        cubes = seen.cubes
        avoid = [*self.held_back.avoid(cubes, self.edge), *self.standing_refusals.moves(cubes, self.edge)]
        if _visits(self.visited, cubes, self.edge) >= MAX_VISITS:  # the guard goes round in circles
            if stuck := blocked(picks_refused(avoid, cubes), cubes):
                raise self._needs_help(stuck, "the moves left go round in circles without")
            raise Stop("no_progress", f"the cubes are where they were {MAX_VISITS} times before")
        self.visited.append(cubes)
        return avoid

    def _ask(self, seen: Observation, avoid: list[AvoidMove]) -> DecideReply:
        from pickgraph.clients.client import PickgraphError

        current = seen.current
        if self.recorder is not None and not isinstance(current, SceneGraph):
            current = self._perceive(current)  # the service's reading: the recorded request asks again
        options = m.DecideOptions(
            guard=self.options.guard, avoid=avoid,
            scores=self.recorder is not None or self.viewer is not None,  # recorded and viewed with them
            build_order="low_first",  # the hand needs room
            clear_for=self.held_back.waiting(seen.cubes, self.edge),
        )  # fmt: skip
        t0 = time.perf_counter()
        try:
            reply = self.client.decide(
                goal=self.known_goal, current=current, guard=options.guard, scores=options.scores,
                avoid=options.avoid, build_order=options.build_order, clear_for=options.clear_for,
            )  # fmt: skip
        except PickgraphError as error:  # e.g. a camera that cannot see a cube behind a stack
            raise self._service_stop(error) from None
        if isinstance(current, SceneGraph):
            self._request = m.DecideRequest(goal=self.known_goal, current=current, options=options)
        self.report.decide_ms.append((time.perf_counter() - t0) * 1e3)
        if self.report.planned_set_asides is None and reply.outlook is not None:
            outlook = reply.outlook
            self.report.planned_set_asides = outlook.set_asides
            needed = "none" if outlook.direct else f"{outlook.set_asides}"
            exact = "" if outlook.exact else f" (bounded search: at least {outlook.lower_bound})"
            self.say(f"  outlook: completable {outlook.completable}, set-asides needed: {needed}{exact}")
        return reply

    def _plan(self, reply: DecideReply, cubes: SceneGraph) -> JointTrajectory:
        """The motion plugin's trajectory for ``reply``'s move; raises its refusal."""
        assert reply.object is not None and reply.target is not None
        if reply.goal is None:
            self._set_aside_reachable(reply.target.position)
        picked = Pose(position=reply.object.position, orientation=reply.object.orientation)
        put = Pose(position=reply.target.position, orientation=reply.target.orientation)
        request = MotionRequest.among(picked, put, self.plugins.cell.joint_positions, cubes)
        t0 = time.perf_counter()
        trajectory = guarded("motion", self.options.motion, "plan", self.plugins.motion.plan, request)
        self.report.plan_ms.append((time.perf_counter() - t0) * 1e3)
        return trajectory

    def _set_aside_reachable(self, spot: tuple[float, float, float]) -> None:
        """Refuse (``MotionRefusal``, at the place) a set-aside spot from which the arm (a
        ``ReachCheck``) could not pick the cube again from above the task's tallest stack, as
        ``draw_task`` asks of the task's own cubes: a cube set down out of that reach would be
        stranded once the stacks are tall."""
        reach = self.pickable.reach
        if reach is None:
            return
        answer = reach.can_reach((spot[0], spot[1], self.top_z))
        if not answer.ok:
            raise MotionRefusal(
                answer.code or "unreachable",
                f"the cube could not be picked there again over the task's tallest stack ({answer.reason})",
                stage="place",
            )

    def _refused(self, reply: DecideReply, refusal: CodedError) -> AvoidMove:
        """Say what the motion plugin refused; the move to avoid from now on."""
        assert reply.object is not None and reply.target is not None
        code, message = refusal.code, refusal.message or str(refusal)
        goal_id = reply.goal.id if reply.goal is not None else None
        where = goal_id or "the table (set aside)"
        self.say(f"  motion refused {reply.object.id} -> {where}: {code}: {message}")
        # A refused set-aside rules out its spot; a refused placement, the move.
        picking = isinstance(refusal, MotionRefusal) and refusal.stage == "pick"
        return AvoidMove(
            object=reply.object.id, goal=goal_id, target=reply.target.position if goal_id is None else None,
            blocker=refusal.entity, reason=f"{code}: {message}"[:500], stage="pick" if picking else "place",
        )  # fmt: skip

    def _decide_and_plan(
        self, seen: Observation
    ) -> tuple[DecideReply, JointTrajectory | None, list[AvoidMove]]:
        """Ask and plan until a move is planned or the service has none: the reply, its trajectory
        (None when the reply is not ``ok``) and the moves avoided (the refused ones added)."""
        avoid = self._moves_to_avoid(seen)
        deferred = self.standing_refusals.deferred(seen.cubes, self.known_goal, self.edge)
        refusals = 0
        while True:
            reply = self._ask(seen, avoid + deferred)
            if reply.status == "deadlock" and (deferred or self.held_back.held):  # all that is left
                self.say("  deferred and held-back moves taken up again: nothing else is left")
                deferred, avoid = [], [m for m in avoid if not m.reason.startswith("held ")]
                self.held_back.release()
                continue
            if reply.status != "ok":
                return reply, None, avoid
            try:
                return reply, self._plan(reply, seen.cubes), avoid
            except CodedError as refusal:  # guarded lets only refusals through (``is_refusal``)
                avoid.append(self._refused(reply, refusal))
                refusals += 1
                if refusals > MAX_REFUSALS_PER_STEP:
                    raise Stop("motion_refused", f"{refusals} motions refused in one step") from None

    def _execute(
        self,
        step: int,
        reply: DecideReply,
        trajectory: JointTrajectory,
        seen: Observation,
        avoid: list[AvoidMove],
    ) -> None:
        assert reply.object is not None and reply.target is not None
        self.standing_refusals.add(avoid, seen.cubes)  # before the move: where the cubes were when refused
        self._record_motion(trajectory)
        done = guarded("sim", self.options.cell, "execute", self.plugins.cell.execute, trajectory)
        if self.recorder is not None:  # where the cell says the arm ended
            names, joints = trajectory.joint_names, self.plugins.cell.joint_positions
            self.recorder.joint_state(self._tick(), names, joints)
        if reply.action == "place":
            self.placed.append((reply.object.type, reply.target.position))
        else:
            self.held_back.hold(reply, self.known_goal, avoid, seen.cubes, self.edge)
        report = self.report
        report.robot_s += done.duration_s
        report.set_asides += reply.action == "set_aside"
        report.knocked += done.knocked
        where = reply.goal.id if reply.goal is not None else "the table (set aside)"
        note = f"  [{'why' if reply.action == 'set_aside' else 'corrected'}: {reply.correction}]"
        self.say(
            f"  {step:2d}. {reply.object.id} (type {reply.object.type}) -> {where}: "
            f"decide {report.decide_ms[-1]:.1f} ms, plan {report.plan_ms[-1]:.0f} ms, "
            f"robot {done.duration_s:.1f} s"
            f"{'  ' + done.message if done.message else ''}{note if reply.corrected else ''}"
        )

    def _record_decision(self, seen: Observation, reply: DecideReply) -> None:
        """The step's scene (the cubes as the client knows them, and the goals) and its decision."""
        if self.recorder is None or self._request is None:
            return
        goals = [
            e.model_copy(update={"kind": "goal", "id": m.GOAL_ID_PREFIX + e.id})
            for e in self.known_goal.entities
        ]
        self.recorder.scene(self._tick(), SceneGraph(entities=[*seen.cubes.entities, *goals]))
        self.recorder.decision(self._tick(), self._request, reply)

    def _record_motion(self, trajectory: JointTrajectory) -> None:
        """The trajectory, and its joint states as played, from now; the clock then at its end."""
        if self.recorder is None:
            return
        start = self._tick()
        self.recorder.trajectory(start, trajectory)
        self.recorder.joint_states(start, trajectory)
        self.clock = start + trajectory.duration

    def _step(self, step: int) -> bool:
        """One step; False when the service has no move left (done, deadlock, no goals)."""
        seen = self._observe(step)
        reply, trajectory, avoid = self._decide_and_plan(seen)
        self._record_decision(seen, reply)
        if self.viewer is not None:
            self.viewer.scene(step, seen.cubes, self.known_goal)
            self.viewer.decision(step, reply)
            if trajectory is not None:
                self.viewer.trajectory(step, trajectory)
        if trajectory is None:
            self.say(f"  service: {reply.status}{': ' + reply.correction if reply.correction else ''}")
            if reply.status == "deadlock" and (
                stuck := blocked(picks_refused(avoid, seen.cubes), seen.cubes)
            ):
                raise self._needs_help(stuck, "no move can finish the task without")
            self.report.ended = reply.status  # type: ignore[assignment]
            if reply.status != "done":
                self.report.stopped = f"service: {reply.status}: {reply.correction}"
            return False
        self._execute(step, reply, trajectory, seen, avoid)
        return True

    # --- the whole episode ----------------------------------------------------------------------

    def run(self) -> EpisodeReport:
        with ExitStack() as stack:
            self._set_up(stack)
            try:
                self._show_goal()
                assert self.task is not None
                # A plan sets each cube aside at most once; clearing the way for refused motions takes more.
                for step in range(1, 5 * self.task.n_objects + 2):
                    if not self._step(step):
                        break
                else:
                    self.report.ended, self.report.stopped = (
                        "out_of_steps",
                        f"no goal configuration after {step} steps",
                    )
            except Stop as stop:
                self.report.ended, self.report.stopped = stop.code, str(stop)
                self.say(f"  {stop.code}: {stop}")
            except PluginFailure as failure:
                self.report.ended, self.report.stopped = "plugin_failed", str(failure)
                self.say(f"  plugin_failed: {failure}")
                return self.report  # the cell's state cannot be trusted: nothing to count
            self._count_filled()
        return self.report

    def _count_filled(self) -> None:
        final = guarded("sim", self.options.cell, "observe", self.plugins.cell.observe)
        cubes = [(np.array(e.position), e.type) for e in final.entities]
        self.report.filled = sum(
            any(t == g.type and np.linalg.norm(p - np.array(g.position)) < self.edge / 2 for p, t in cubes)
            for g in self.goal.entities
        )

    # --- bookkeeping ----------------------------------------------------------------------------

    def _judge(self, truth: SceneGraph) -> None:
        """Score the network's own pair on the cell's true state, where placements alone can finish it."""
        from pickgraph.policy.rules import TaskState
        from pickgraph.policy.search import Feasibility
        from pickgraph.service.convert import scene_of_goal

        scene = scene_of_goal(self.goal, truth, self.edge)
        state = TaskState.of(scene)
        search = Feasibility(state.layout)
        if state.done or not search.completable(state):
            return
        raw = self.planner.decide(scene, guard=False)
        self.report.judged += 1
        if raw.object is not None and raw.goal is not None:
            obj, goal_index = scene.ids.index(raw.object.id), scene.ids.index(raw.goal.id) - scene.n_objects
            self.report.valid += state.is_valid(obj, goal_index)
            self.report.correct += (obj, goal_index) in search.good_moves(state)

    def _note_beside(self, cubes: SceneGraph) -> None:
        """Add the ``cubes`` outside the cell's workspace to ``report.beside_workspace``."""
        (x0, x1), (y0, y1) = self.description.workspace_x_m, self.description.workspace_y_m
        for e in cubes.entities:
            x, y, _ = e.position
            if not (x0 <= x <= x1 and y0 <= y <= y1) and e.id not in self.report.beside_workspace:
                self.report.beside_workspace.append(e.id)

    def _leave_out(self, out: list[Unpickable], short: dict[int, tuple[int, int]]) -> None:
        """Say which cubes are left out (each once); raise ``Stop`` (``needs_help``) when the goals
        need one: its type has fewer cubes left than goals."""
        known = {(c.id, c.code) for c in self.report.left_out}
        for cube in out:
            if (cube.id, cube.code) not in known:
                self.report.left_out.append(cube)
                spare = "" if cube.type in short else "; a spare: the cubes left are enough for the goals"
                self.say(f"  left out: {cube}{spare}")
        if needed := [cube for cube in out if cube.type in short]:
            counts = ", ".join(
                f"{short[t][0]} type-{t} cubes left for {short[t][1]} goals" for t in sorted(short)
            )
            raise self._needs_help(needed, "the goals need", f" ({counts})")

    def _needs_help(self, cubes: list[Unpickable], clause: str, tail: str = "") -> Stop:
        """The ``needs_help`` end naming ``cubes`` (kept in ``report.help``): '<cube>; <cube>; ``clause``
        it/them``tail``'."""
        self.report.help = cubes
        it = "it" if len(cubes) == 1 else "them"
        return Stop("needs_help", f"{'; '.join(map(str, cubes))}; {clause} {it}{tail}")


def _visits(visited: list[SceneGraph], cubes: SceneGraph, edge: float) -> int:
    """How many of the ``visited`` scenes had these cubes: as many of each type, each within half an
    edge of one of its type."""

    def same(a: SceneGraph, b: SceneGraph) -> bool:
        return len(a.entities) == len(b.entities) and all(
            any(
                f.type == e.type and np.linalg.norm(np.subtract(f.position, e.position)) < edge / 2
                for f in b.entities
            )
            for e in a.entities
        )

    return sum(same(cubes, earlier) for earlier in visited)
