"""What a pick-and-place motion keeps clear of (``Surroundings``, from a request's obstacles) and
the clearance checks of its candidate paths and sampled trajectories (``ClearanceChecks``).

The arm, hand and fingers (``kinematics``' collision model) and the held cube keep ``keep_clear``
from every cube but the picked one, through the whole motion; only the cubes under the pick and
under the goal (which the held cube stands on, and beside which the fingers reach down) get
``support_clearance`` from the arm, and none from the held cube; on the lift, neither do the cubes
wholly below the held cube's bottom (lifted straight up, it only moves away from them: a cube
dropped beside a stack does not pin the stack's top).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from pickgraph.plugins.motion.arm import Arm
from pickgraph.plugins.motion.clearance import (
    CLEAR,
    Clearance,
    Cubes,
    SphereCover,
    densify,
    pieces_clearance,
)
from pickgraph.plugins.motion.kinematics import FloatArray
from pickgraph.plugins.motion.primitive import yaw_of
from pickgraph.plugins.motion.timing import JointPath
from pickgraph.plugins.motion.trajectory import SampledTrajectory
from pickgraph.proto.geometry import quaternion_to_matrix
from pickgraph.proto.motion import MotionRequest

COARSE_STEP = 0.02  # rad between joint samples of a first clearance check of a candidate path
CHECK_STEP = 0.004  # rad between them when the first check failed
CHECK_MARGIN = 0.0005
"""The fingers and the held cube are planned clear by this much more than ``keep_clear`` (m), so
that an independent check of the played trajectory on samples of their surfaces
(tests/clearance_check.py, 1 kHz, 1 mm grid, which understates distances by up to 0.7 mm) finds
them clear too. The capsules (hand and links) get none: the planner's distance to a capsule is
exact. Why these values: docs/results.md, "#24 motion"."""


@dataclass(frozen=True)
class Surroundings:
    """The cubes a motion keeps clear of: ``arm`` with the arm's required clearances, ``placed``
    the same and the placed cube (after the release), ``held`` for the held cube (the columns under
    the pick and the goal left out), ``lifted`` for it on the lift (also the cubes wholly below it
    at the pick); ``names`` of ``placed``'s cubes. ``held_index`` and ``lifted_index`` give each
    of their cubes' index in ``arm``."""

    arm: Cubes
    placed: Cubes
    held: Cubes
    lifted: Cubes
    held_index: np.ndarray
    lifted_index: np.ndarray
    names: list[str]

    def named_as_arm(self, clearance: Clearance, lifting: bool) -> Clearance:
        """A clearance of ``lifted`` (``lifting``) or ``held`` with its cube numbered as in ``arm``."""
        if clearance.cube < 0:
            return clearance
        index = self.lifted_index if lifting else self.held_index
        return dataclasses.replace(clearance, cube=int(index[clearance.cube]))


def surroundings(
    request: MotionRequest,
    pick: FloatArray,
    place: FloatArray,
    place_yaw: float,
    cube_size: float,
    keep_clear: float,
    support_clearance: float,
) -> Surroundings:
    """The obstacles as cubes, less the picked one (and with the placed cube, for after the
    release): the columns under the pick and the goal, and the placed cube, get
    ``support_clearance`` from the arm and none from the held cube."""
    centres = np.asarray(request.obstacles, dtype=float).reshape(-1, 3)
    yaws = np.full(len(centres), np.nan)
    for k, quaternion in enumerate(request.obstacle_orientations):
        rotation = quaternion_to_matrix(np.asarray(quaternion))
        if abs(rotation[2, 2]) > math.cos(math.radians(10.0)):  # resting on a face: yaw known
            yaws[k] = yaw_of(rotation)
    names = list(request.obstacle_ids) or [
        "the cube at ({:.3f}, {:.3f}, {:.3f})".format(*centre) for centre in centres
    ]
    half = cube_size / 2
    keep = np.linalg.norm(centres - pick, axis=1) >= half  # the picked cube is no obstacle
    centres, yaws = centres[keep], yaws[keep]
    names = [name for name, kept in zip(names, keep, strict=True) if kept] + ["the cube just placed"]

    def under(spot: FloatArray) -> np.ndarray:
        return (np.linalg.norm(centres[:, :2] - spot[:2], axis=1) < half) & (centres[:, 2] < spot[2])

    support = under(pick) | under(place)
    # A millimetre of slack, as for the table: settled cubes sink a hair.
    below = centres[:, 2] + half <= pick[2] - half + 1e-3
    required = np.where(support, support_clearance, keep_clear)
    arm = Cubes(centres, yaws, cube_size, required)
    placed = Cubes(
        np.vstack([centres, place]),
        np.append(yaws, place_yaw),
        cube_size,
        np.append(required, support_clearance),
    )
    held, lifted = ~support, ~support & ~below

    def only(mask: np.ndarray) -> Cubes:
        return Cubes(centres[mask], yaws[mask], cube_size, required[mask])

    return Surroundings(
        arm, placed, only(held), only(lifted), np.nonzero(held)[0], np.nonzero(lifted)[0], names
    )


@dataclass(frozen=True)
class ClearanceChecks:
    """The clearance checks of ``arm`` with its fingers ``open_width`` apart and of the cube it
    holds (``held``, its sphere cover in the hand's frame)."""

    arm: Arm
    open_width: float
    held: SphereCover

    def clearances(
        self, candidates: list[list[FloatArray]], cubes: Cubes, held: SphereCover | None
    ) -> list[Clearance]:
        """The worst clearance of each candidate (a list of joint paths, densified to ``CHECK_STEP``),
        all checked at once; ``held``: of the held cube alone. The fingers count as open: closed,
        they are inside the held cube's place."""
        out = self.clearances_at(candidates, cubes, held, COARSE_STEP)
        # A coarse check pads each sample by the motion to its neighbours: re-check what it failed.
        failed = [k for k, clearance in enumerate(out) if not clearance.ok]
        if failed:
            finer = self.clearances_at([candidates[k] for k in failed], cubes, held, CHECK_STEP)
            for k, clearance in zip(failed, finer, strict=True):
                out[k] = clearance
        return out

    def held_clearances(
        self, candidates: list[list[FloatArray]], around: Surroundings, lifting: bool
    ) -> list[Clearance]:
        """``clearances`` of the held cube (on the lift: ``lifting``), its cubes numbered as in
        ``around.arm``."""
        cubes = around.lifted if lifting else around.held
        return [around.named_as_arm(c, lifting) for c in self.clearances(candidates, cubes, self.held)]

    def clearances_at(
        self, candidates: list[list[FloatArray]], cubes: Cubes, held: SphereCover | None, step: float
    ) -> list[Clearance]:
        pieces = [densify(path, step) for paths in candidates for path in paths]
        results = pieces_clearance(
            pieces, cubes, self.open_width, held, held is None, CHECK_MARGIN, robot=self.arm
        )
        out, k = [], 0
        for paths in candidates:
            out.append(
                min(results[k : k + len(paths)], key=lambda clearance: clearance.margin, default=CLEAR)
            )
            k += len(paths)
        return out

    def ranked(
        self, candidates: list[tuple[FloatArray, FloatArray]], around: Surroundings, placing: bool
    ) -> Iterator[tuple[tuple[FloatArray, FloatArray], Clearance]]:
        """Each candidate (two joint paths, in order) with its worst clearance: of the arm on both
        (the second of a ``placing`` beside the placed cube: the retreat retraces it), and of the
        held cube on the descent (the lift retraces it) or on both paths of a placing. The first
        candidate is checked alone (it is the best ranked, and usually clear); the rest together,
        in one pass through numpy. The first placing is not checked here at all: the check of the
        sampled trajectory, which every plan gets, is the same check, and the first is usually clear."""
        if placing and candidates:
            yield candidates[0], CLEAR
        for batch in (candidates[:0] if placing else candidates[:1], candidates[1:]):
            if not batch:
                continue
            if placing:
                checks = [
                    self.clearances([[first] for first, _ in batch], around.arm, None),
                    self.clearances([[second] for _, second in batch], around.placed, None),
                    self.held_clearances([[first, second] for first, second in batch], around, False),
                ]
            else:
                checks = [
                    self.clearances([[first, second] for first, second in batch], around.arm, None),
                    self.held_clearances([[second] for _, second in batch], around, True),
                ]
            for k, candidate in enumerate(batch):
                yield candidate, min((check[k] for check in checks), key=lambda clearance: clearance.margin)

    def sampled_clearance(self, samples: SampledTrajectory, around: Surroundings) -> Clearance:
        """The clearance of the trajectory as sampled: the arm throughout (beside the placed cube
        after the release), the held cube from the lift to the release. First on the samples
        ``COARSE_STEP`` apart in joint space (the padding for the motion between them covers the
        rest); only if that fails, on every sample."""
        return self.clearance_of(samples.positions, samples.during, around, thin=True)

    def clearance_of(
        self, positions: FloatArray, during: Callable[..., np.ndarray], around: Surroundings, thin: bool
    ) -> Clearance:
        """``sampled_clearance`` of joint samples ``positions`` whose segments ``during`` masks;
        ``thin``: first on the samples ``COARSE_STEP`` apart."""
        lifting = during("lift")
        carried = during("transfer", "descend_place")
        released = during("open", "retreat")
        checks = (
            (~released, around.arm, None),
            (released, around.placed, None),
            (lifting, around.lifted, self.held),
            (carried, around.held, self.held),
        )

        def worst(rows: np.ndarray) -> Clearance:
            results = [
                pieces_clearance(
                    [positions[rows & mask]],
                    cubes,
                    self.open_width,
                    held,
                    held is None,
                    CHECK_MARGIN,
                    robot=self.arm,
                )[0]
                for mask, cubes, held in checks
            ]
            results[2] = around.named_as_arm(results[2], lifting=True)
            results[3] = around.named_as_arm(results[3], lifting=False)
            return min(results, key=lambda clearance: clearance.margin)

        every = np.ones(len(positions), dtype=bool)
        if not thin:
            return worst(every)
        travel = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(positions, axis=0)).max(axis=1))])
        milestone = np.floor(travel / COARSE_STEP)
        thinned = np.concatenate([[True], milestone[1:] != milestone[:-1]])
        thinned[-1] = True
        coarse = worst(thinned)
        return coarse if coarse.ok else worst(every)

    def motions_clearance(self, motions: list[list[JointPath | None]], around: Surroundings) -> Clearance:
        """``sampled_clearance`` of the untimed paths: each sampled ``COARSE_STEP`` apart along its
        chord length (so at most that far apart in every joint), and where that fails
        ``CHECK_STEP`` apart, as the candidates' own checks are; a sample at a segment's boundary
        belongs to both."""
        paths = [path for paths in motions for path in paths if path is not None]
        clearance = CLEAR
        for step in (COARSE_STEP, CHECK_STEP):
            rows: list[FloatArray] = []
            spans: list[tuple[str, int, int]] = []
            for path in paths:
                s = np.linspace(0.0, path.length, max(2, math.ceil(path.length / step) + 1))
                s = np.union1d(s, [end for _, end, _ in path.marks])  # every segment has its ends
                start = sum(len(r) for r in rows)
                rows.append(path(s))
                begins = [0.0] + [end for _, end, _ in path.marks]
                for (name, end, _), begin in zip(path.marks, begins, strict=False):
                    inside = np.nonzero((s >= begin - 1e-12) & (s <= end + 1e-12))[0]
                    spans.append((name, start + int(inside[0]), start + int(inside[-1])))
            positions = np.concatenate(rows)
            release = next(last for name, _, last in spans if name == "descend_place")
            spans.append(("open", release, release))  # the placed cube is there from the release on

            def during(
                *names: str, marked: list[tuple[str, int, int]] = spans, count: int = len(positions)
            ) -> np.ndarray:
                mask = np.zeros(count, dtype=bool)
                for name, first, last in marked:
                    if name in names:
                        mask[first : last + 1] = True
                return mask

            clearance = self.clearance_of(positions, during, around, thin=False)
            if clearance.ok:
                break
        return clearance


def less_tight(
    tightest: tuple[Clearance, str] | None, clearance: Clearance, names: list[str]
) -> tuple[Clearance, str]:
    """Keep the failure with the largest margin: the motion that came closest to keeping clear."""
    if tightest is not None and tightest[0].margin >= clearance.margin:
        return tightest
    index = clearance.cube
    name = names[index] if 0 <= index < len(names) else "the cube just placed"
    return clearance, name
