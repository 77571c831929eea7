"""How far the Panda stays from the cubes around it, on a sampled joint path.

The collision model of ``kinematics`` (Franka's capsules and finger boxes) is covered by spheres:
a capsule by spheres on its axis spaced half its radius apart, each grown so that their union holds
the capsule (it overreaches by at most 3% of the radius, 1.9 mm for the largest); a box by one
sphere per cell of a grid of cells at most ``BOX_CELL_M`` on a side (radius the cell's half
diagonal: it overreaches a face by ~1.9 mm). A held cube is covered the same way. Distances from the
sphere centres to the cubes are exact (a point against a box turned about z), so the clearance this
module reports is never larger than the model's true clearance; it is smaller by at most ~2 mm.

A cube of unknown yaw counts as the upright cylinder around it (radius edge/√2).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from pickgraph.plugins.motion.kinematics import (
    CAPSULES,
    FINGER_BOXES,
    FINGER_JOINT_Z,
    HAND,
    HAND_TCP_D,
    LINK_NAMES,
    Box,
    FloatArray,
    link_frames,
)

BOX_CELL_M = 0.007
"""Largest side of the grid cells that cover the fingertips' boxes with spheres."""
COARSE_CELL_M = 0.012
"""The same for the fingers' upper boxes: 2 cm or more above the tips, next to the hand's capsule."""


@dataclass(frozen=True)
class SphereCover:
    """Spheres fixed to the links: ``link`` indexes ``LINK_NAMES``, ``centres`` are in its frame."""

    link: NDArray[np.int64]  # (s,)
    centres: FloatArray  # (s, 3)
    radii: FloatArray  # (s,)

    @functools.cached_property
    def by_link(self) -> list[tuple[int, FloatArray, FloatArray, float]]:
        """Per link: its index, its spheres' centres and radii, and the farthest centre from its origin."""
        groups = []
        for link in np.unique(self.link):
            mine = self.link == link
            lever = float(np.linalg.norm(self.centres[mine], axis=1).max())
            groups.append((int(link), self.centres[mine], self.radii[mine], lever))
        return groups

    def world_centres(self, frames: FloatArray) -> FloatArray:
        """Sphere centres ``(n, s, 3)`` for link frames ``(n, links, 4, 4)``."""
        out = np.empty((len(frames), len(self.link), 3))
        for link in np.unique(self.link):  # per link: one (n, 3, 3) @ (3, m) product
            mine = self.link == link
            rotated = frames[:, link, :3, :3] @ self.centres[mine].T
            out[:, mine] = np.swapaxes(rotated, 1, 2) + frames[:, link, None, :3, 3]
        return out


def _capsule_spheres(start: FloatArray, end: FloatArray, radius: float) -> tuple[FloatArray, FloatArray]:
    length = float(np.linalg.norm(end - start))
    count = max(2, math.ceil(length / (0.5 * radius)) + 1)
    spacing = length / (count - 1)
    centres = start + np.linspace(0.0, 1.0, count)[:, None] * (end - start)
    # Every point of the capsule is within radius of its axis and spacing/2 of a centre along it.
    return centres, np.full(count, math.hypot(radius, 0.5 * spacing))


def box_spheres(
    centre: FloatArray, half_size: FloatArray, roll: float = 0.0, cell: float = BOX_CELL_M
) -> tuple[FloatArray, FloatArray]:
    """Spheres whose union holds the box: one per grid cell, radius the cell's half diagonal."""
    counts = np.maximum(1, np.ceil(2 * np.asarray(half_size) / cell)).astype(int)
    sides = 2 * np.asarray(half_size) / counts
    axes = [(np.arange(n) + 0.5) * side - h for n, side, h in zip(counts, sides, half_size, strict=True)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    c, s = math.cos(roll), math.sin(roll)
    rotation = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    return grid @ rotation.T + np.asarray(centre), np.full(len(grid), 0.5 * float(np.linalg.norm(sides)))


def _panda_cover() -> SphereCover:
    links, centres, radii = [], [], []
    for capsule in CAPSULES:
        start, end = capsule.ends()
        points, r = _capsule_spheres(start, end, capsule.radius)
        links += [LINK_NAMES.index(capsule.link)] * len(points)
        centres.append(points)
        radii.append(r)
    for box in FINGER_BOXES:
        points, r = _box_cover(box)
        links += [LINK_NAMES.index(box.link)] * len(points)
        centres.append(points)
        radii.append(r)
    return SphereCover(np.array(links), np.concatenate(centres), np.concatenate(radii))


def _box_cover(box: Box) -> tuple[FloatArray, FloatArray]:
    tip = box.centre[2] == max(other.centre[2] for other in FINGER_BOXES)
    cell = BOX_CELL_M if tip else COARSE_CELL_M
    return box_spheres(np.asarray(box.centre), np.asarray(box.half_size), box.roll, cell)


PANDA_COVER = _panda_cover()
FINGERTIP_REACH = float(
    max(
        centre[2] + radius
        for link, centre, radius in zip(PANDA_COVER.link, PANDA_COVER.centres, PANDA_COVER.radii, strict=True)
        if LINK_NAMES[link].startswith("panda_finger")
    )
    + FINGER_JOINT_Z
    - HAND_TCP_D
)
"""How far below the tool centre point the fingers' sphere cover reaches (the boxes: 9.5 mm)."""


class CoveredRobot(Protocol):
    """A robot whose bodies are covered by spheres: what ``pieces_clearance`` needs of it."""

    link_names: tuple[str, ...]
    finger_links: frozenset[int]
    cover: SphereCover

    def link_frames(self, q: FloatArray, finger_width: float) -> FloatArray: ...


class _PandaBodies:
    link_names: tuple[str, ...] = LINK_NAMES
    finger_links: frozenset[int] = frozenset(
        k for k, name in enumerate(LINK_NAMES) if name.startswith("panda_finger")
    )
    cover: SphereCover = PANDA_COVER

    def link_frames(self, q: FloatArray, finger_width: float) -> FloatArray:
        return link_frames(q, finger_width)


PANDA_BODIES = _PandaBodies()


@dataclass(frozen=True)
class Cubes:
    """The cubes to keep clear of: centres ``(k, 3)``, yaws ``(k,)`` (NaN: unknown), their edge,
    and the clearance each needs (``(k,)``, m)."""

    centres: FloatArray
    yaws: FloatArray
    edge: float
    required: FloatArray

    def __len__(self) -> int:
        return len(self.centres)


def distance_to_cubes(points: FloatArray, cubes: Cubes) -> FloatArray:
    """Signed distance ``(m, k)`` from each point ``(m, 3)`` to each cube's surface (< 0 inside)."""
    return cube_distance(points[:, None, :] - cubes.centres[None, :, :], cubes.yaws[None, :], cubes.edge)


def cube_distance(offset: FloatArray, yaw: FloatArray, edge: float) -> FloatArray:
    """Signed distance to the surface of a cube of ``edge`` from points at ``offset`` ``(..., 3)``
    from its centre; ``yaw`` (broadcast against ``offset[..., 0]``) NaN for an unknown yaw."""
    yaw = np.asarray(yaw, dtype=float)
    known = np.isfinite(yaw)
    if known.all():
        return _box_distance(offset, np.cos(yaw), np.sin(yaw), 0.5 * edge)
    if not known.any():
        return _cylinder_distance(offset, 0.5 * edge)
    shape = offset.shape[:-1]
    known = np.broadcast_to(known, shape)
    yaw = np.broadcast_to(yaw, shape)
    out = np.empty(shape)
    out[known] = _box_distance(offset[known], np.cos(yaw[known]), np.sin(yaw[known]), 0.5 * edge)
    out[~known] = _cylinder_distance(offset[~known], 0.5 * edge)
    return out


def _box_distance(offset: FloatArray, cos: FloatArray, sin: FloatArray, half: float) -> FloatArray:
    """In the cube's frame (turned by its yaw), the distance to ``[-half, half]^3``."""
    x, y, z = offset[..., 0], offset[..., 1], offset[..., 2]
    ex = np.abs(cos * x + sin * y) - half
    ey = np.abs(cos * y - sin * x) - half
    ez = np.abs(z) - half
    outside = np.sqrt(np.maximum(ex, 0.0) ** 2 + np.maximum(ey, 0.0) ** 2 + np.maximum(ez, 0.0) ** 2)
    return outside + np.minimum(np.maximum(np.maximum(ex, ey), ez), 0.0)


def _cylinder_distance(offset: FloatArray, half: float) -> FloatArray:
    """The distance to the upright cylinder that holds the cube whatever its yaw."""
    radial = np.hypot(offset[..., 0], offset[..., 1]) - half * math.sqrt(2.0)
    vertical = np.abs(offset[..., 2]) - half
    return np.hypot(np.maximum(radial, 0.0), np.maximum(vertical, 0.0)) + np.minimum(
        np.maximum(radial, vertical), 0.0
    )


@dataclass(frozen=True)
class Clearance:
    """The tightest spot of a path: ``margin`` (clearance less the required clearance, m) of cube
    ``cube`` at sample ``sample``, reached by link ``link``; ``margin = inf`` when nothing was near."""

    margin: float
    cube: int
    sample: int
    link: str

    @property
    def ok(self) -> bool:
        return self.margin >= 0.0


CLEAR = Clearance(math.inf, -1, -1, "")


def path_clearance(
    q: FloatArray,
    cubes: Cubes,
    finger_width: float,
    held: SphereCover | None = None,
    arm: bool = True,
) -> Clearance:
    """The worst clearance margin of the Panda (and of ``held``) over the joint samples ``q``, one
    path; ``pieces_clearance`` with a single piece."""
    return pieces_clearance([q], cubes, finger_width, held, arm)[0]


def pieces_clearance(
    pieces: list[FloatArray],
    cubes: Cubes,
    finger_width: float,
    held: SphereCover | None = None,
    arm: bool = True,
    box_margin: float = 0.0,
    robot: CoveredRobot = PANDA_BODIES,
) -> list[Clearance]:
    """The worst clearance margin of the Panda (and of ``held``, spheres fixed to the hand) over
    each path of joint samples ``(n_i, 7)`` in ``pieces`` (``arm=False``: of ``held`` alone), the
    motion between a path's samples included: a link's requirement grows by half of how far any of
    its points moves to or from the neighbouring samples (``|Δt| + ‖ΔR‖·|p|``, a bound). All pieces
    go through numpy at once: checking the candidate motions together costs little more than one.

    Links whose bounding sphere stays farther from the cubes' bounding box than any requirement are
    skipped without computing their spheres: near the table only the hand and the fingers are.
    ``box_margin`` is required beyond the cubes' clearance of the boxes only (the fingers, and the
    held cube): their covers are grids of spheres, the capsules' are exact. ``robot``: whose
    bodies (the Panda's by default).
    """
    if len(cubes) == 0 or (held is None and not arm) or not any(len(piece) for piece in pieces):
        return [CLEAR] * len(pieces)
    q = np.concatenate([piece for piece in pieces if len(piece)])
    owner = np.concatenate([np.full(len(piece), k) for k, piece in enumerate(pieces)])
    same_piece = owner[1:] == owner[:-1]
    frames = robot.link_frames(q, finger_width)
    covers = ([robot.cover] if arm else []) + ([held] if held is not None else [])
    grow = 0.5 * cubes.edge * math.sqrt(3.0) + float(cubes.required.max())
    low, high = cubes.centres.min(axis=0) - grow, cubes.centres.max(axis=0) + grow
    rotations, origins = frames[..., :3, :3], frames[..., :3, 3]  # (n, links, ...)
    turns = np.linalg.norm(np.diff(rotations, axis=0), axis=(2, 3)) * same_piece[:, None]  # (n - 1, links)
    shifts = np.linalg.norm(np.diff(origins, axis=0), axis=2) * same_piece[:, None]
    distance_to_box = np.linalg.norm(np.maximum(np.maximum(low - origins, origins - high), 0.0), axis=2)
    worst = np.full(len(q), np.inf)
    worst_cube = np.full(len(q), -1)
    worst_link = np.full(len(q), -1)
    for cover in covers:
        for link, local, radii, lever in cover.by_link:
            boxed = cover is held or link in robot.finger_links
            extra = box_margin if boxed else 0.0
            steps = shifts[:, link] + lever * turns[:, link]
            padding = np.zeros(len(q))
            padding[1:] = 0.5 * steps
            padding[:-1] = np.maximum(padding[:-1], 0.5 * steps)
            # The link's bounding sphere about its origin, against the cubes' bounding box.
            bound = lever + float(radii.max()) + padding
            rows = np.nonzero(distance_to_box[:, link] < bound)[0]
            if len(rows) == 0:
                continue
            rotation, origin = rotations[:, link], origins[:, link]
            # Then each (sample, cube) pair on its own: most cubes are far from the link at any time.
            reach = bound[rows, None] + 0.5 * cubes.edge * math.sqrt(3.0) + cubes.required[None, :] + extra
            apart = np.linalg.norm(origin[rows, None, :] - cubes.centres[None, :, :], axis=-1)
            pair_rows, pair_cubes = np.nonzero(apart < reach)
            if len(pair_rows) == 0:
                continue
            samples = rows[pair_rows]
            centres = np.swapaxes(rotation[samples] @ local.T, 1, 2) + origin[samples, None, :]  # (p, m, 3)
            offset = centres - cubes.centres[pair_cubes, None, :]
            gaps = cube_distance(offset, cubes.yaws[pair_cubes, None], cubes.edge)
            margins = (
                (gaps - radii[None, :]).min(axis=1) - cubes.required[pair_cubes] - padding[samples] - extra
            )
            # The smallest margin per sample: sorted by sample, then margin; the first of each sample.
            order = np.lexsort((margins, samples))
            first = order[np.concatenate([[True], samples[order][1:] != samples[order][:-1]])]
            chosen = first[margins[first] < worst[samples[first]]]
            worst[samples[chosen]] = margins[chosen]
            worst_cube[samples[chosen]] = pair_cubes[chosen]
            worst_link[samples[chosen]] = link
    return _worst_per_piece(len(pieces), owner, worst, worst_cube, worst_link, robot.link_names)


def _worst_per_piece(
    count: int,
    owner: np.ndarray,
    worst: FloatArray,
    worst_cube: np.ndarray,
    worst_link: np.ndarray,
    link_names: tuple[str, ...],
) -> list[Clearance]:
    """Each piece's smallest margin (its samples are those ``owner`` gives it), with the cube, the
    sample within the piece and the link; ``CLEAR`` where no sample came near a cube."""
    results = []
    for k in range(count):
        mine = np.nonzero(owner == k)[0]
        if len(mine) == 0 or not np.isfinite(worst[mine]).any():
            results.append(CLEAR)
            continue
        at = int(mine[np.argmin(worst[mine])])
        link = link_names[int(worst_link[at])]
        results.append(Clearance(float(worst[at]), int(worst_cube[at]), at - int(mine[0]), link))
    return results


def densify(path: FloatArray, max_step: float) -> FloatArray:
    """``path`` with joint-space points added between waypoints, at most ``max_step`` rad apart."""
    if len(path) < 2:
        return path
    steps = np.abs(np.diff(path, axis=0)).max(axis=1)
    counts = np.maximum(1, np.ceil(steps / max_step)).astype(int)
    start = np.repeat(np.arange(len(counts)), counts)  # the waypoint each new point starts from
    fraction = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    fraction = fraction / np.repeat(counts, counts)
    points = path[start] + fraction[:, None] * (path[start + 1] - path[start])
    return np.vstack([points, path[-1:]])


def _join(a: SphereCover, b: SphereCover) -> SphereCover:
    return SphereCover(
        np.concatenate([a.link, b.link]),
        np.concatenate([a.centres, b.centres]),
        np.concatenate([a.radii, b.radii]),
    )


def held_cube_cover(
    edge: float, centre_below_tcp: float, hand: int = HAND, tcp_in_hand: FloatArray | None = None
) -> SphereCover:
    """A held cube as spheres fixed to the body ``hand``: its centre ``centre_below_tcp`` below the
    tool centre point, on the finger axis (the TCP's z axis, towards the fingertips), faces along
    the TCP's axes. ``tcp_in_hand``: the TCP's pose in the body's frame (the Panda's hand: its z
    axis, ``HAND_TCP_D`` along)."""
    if tcp_in_hand is None:
        tcp_in_hand = np.eye(4)
        tcp_in_hand[2, 3] = HAND_TCP_D
    half = 0.5 * edge
    points, radii = box_spheres(np.array([0.0, 0.0, centre_below_tcp]), np.full(3, half), cell=edge / 2)
    points = points @ tcp_in_hand[:3, :3].T + tcp_in_hand[:3, 3]
    return SphereCover(np.full(len(points), hand), points, radii)
