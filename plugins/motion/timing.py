"""Timing a joint path with TOPP-RA (toppra), then bounding its jerk by a moving average.

A motion is a joint path ``q(s)``: a C² cubic spline through its waypoints, ``s`` the chord length
in joint space (``JointPath``). It starts and ends at rest and may pass through via points (where
two straight lines of the primitive meet) without stopping, so long as the path is smooth there.

1. **Time-optimal under velocity and acceleration limits.** toppra's ``TOPPRA`` (reachability
   analysis) with a joint velocity and a joint acceleration constraint gives the fastest path
   velocity ``ṡ(s)`` on a grid of ``s``, from rest to rest. Each stretch of the path may have its
   own speed scale ``k`` (``SpeedScales``): there the limits are ``k`` of the velocity limits and
   ``k²`` of the acceleration limits. Between grid points the path acceleration is constant
   (toppra's ``ParametrizeConstAccel``), so the time law ``s(t)`` is piecewise quadratic and lasts
   ``T``; its acceleration steps, so its jerk is unbounded.
2. **Jerk, by moving averages of the time law** (smoothing the velocity profile before
   re-parametrising, as toppra's authors suggest in its issue 133): first
   ``s_τ(t) = (1/τ) ∫_{t-τ}^{t} s(u) du`` with ``s`` held at 0 before the start and at the path's
   end after ``T``, then the same over a second window ``τ₂``. The result stays on the path, lasts
   ``T + τ + τ₂``, starts and ends at rest with zero acceleration, and its derivatives are
   differences: ``ṡ_τ = (s(t) - s(t-τ))/τ``, ``s̈_τ = (ṡ(t) - ṡ(t-τ))/τ``,
   ``s⃛_τ = (s̈(t) - s̈(t-τ))/τ``, and likewise over ``τ₂``. Velocity and acceleration are averages
   of feasible ones, so stay (nearly) within the limits; a joint whose acceleration swings between
   ``±a`` gets a jerk of at most ``2a/τ`` from the ``q' s⃛`` term (the second average keeps that
   bound and makes the jerk continuous, smoothing TOPP-RA's chatter along a velocity limit). The
   windows start at ``τ = 2 max(a/j)`` over the joints (``a``, ``j`` as scaled), ``τ₂ = 2τ``, and ``τ``
   grows while the jerk, curvature terms (``3 q'' ṡ s̈`` and the path's third derivative times
   ``ṡ³``) included, is over the limits.
3. **Checked, then stretched.** The result is sampled at ``check_rate_hz`` and at every breakpoint
   of its jerk; whatever is still over ``ceiling`` of a limit is removed by the least uniform time
   scaling (stretching time by ``f`` divides velocity, acceleration and jerk by ``f``, ``f²``, ``f³``).

Robot data (limits) is passed in as ``Limits``; this module knows no robot.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import BSpline, PPoly, make_interp_spline
from toppra.constraint import DiscretizationType
from toppra.constraint.linear_constraint import LinearConstraint, canlinear_colloc_to_interpolate
from toppra.interpolator import AbstractGeometricPath

from pickgraph.plugins.motion.limits import Limits

FloatArray = NDArray[np.float64]

GRID_INTERVALS = 120
"""TOPP-RA's grid: the path's knots, with every interval longer than ``length / GRID_INTERVALS``
split. A coarser grid is more conservative (slower); a finer one costs planning time."""
BOUND_GRID_INTERVALS = 1000
"""The grid of ``time_optimal_bound``: fine enough that the bound is within a hair of the true one."""
CHECK_OVERSAMPLING = 4
"""Limits are checked this many times more often than the rate they are promised at."""
WINDOW_GROWTH = 4
RETRY_SCALES = (1.0, 1.15, 0.7, 1.3, 0.5)
"""The grids tried, as multiples of the intervals asked for, when toppra fails on one."""
"""How many times the averaging window may grow before what is left is stretched."""


# --- paths ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class JointPath:
    """A C⁴ joint path: the quintic spline through ``waypoints`` with ``s`` their cumulative chord
    length (its third and fourth derivatives zero at the ends; two waypoints give the straight
    joint-space line). Quintic, so that the path's third derivative, which the jerk has a term of,
    is continuous: a cubic's steps at every waypoint.

    ``marks`` name the stretches of the path in order, each ``(name, s_end, speed)``: the segment
    ``name`` ends at ``s_end`` and is played within ``speed`` of the velocity limits (``speed²``
    of acceleration, ``speed³`` of jerk). The last mark ends at ``length``.
    """

    spline: PPoly
    length: float
    knots: FloatArray
    marks: tuple[tuple[str, float, float], ...]

    @staticmethod
    def through(waypoints: FloatArray, marks: Sequence[tuple[str, int, float]]) -> JointPath | None:
        """The path through ``waypoints`` ``(n, dof)``, its segments ``(name, last waypoint index,
        speed)``; None when the waypoints do not move."""
        steps = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
        if steps.sum() < 1e-9:
            return None
        chord = np.concatenate([[0.0], np.cumsum(steps)])
        keep = np.concatenate([[True], steps > 1e-12])
        spline = _quintic(chord[keep], waypoints[keep])
        ends = tuple((name, float(chord[index]), speed) for name, index, speed in marks)
        return JointPath(spline, float(chord[-1]), chord[keep], ends)

    def __call__(self, s: FloatArray, order: int = 0) -> FloatArray:
        return np.asarray(self.spline(s, order))

    def speed_at(self, s: FloatArray, widen: float = 0.0) -> FloatArray:
        """The speed scale at each ``s``: the least of the segments within ``widen`` of it (a
        point on a boundary is in both segments)."""
        ends = np.array([end for _, end, _ in self.marks])
        begins = np.concatenate([[0.0], ends[:-1]])
        speeds = np.array([speed for *_, speed in self.marks])
        s = np.asarray(s, dtype=float)[..., None]
        near = (begins <= s + widen) & (ends >= s - widen)
        return np.where(near, speeds, np.inf).min(axis=-1)

    def grid(self, intervals: int) -> FloatArray:
        """The knots, and the marks, with every interval longer than ``length / intervals`` split evenly."""
        points = np.unique(np.concatenate([self.knots, [end for _, end, _ in self.marks]]))
        points = points[(points >= 0.0) & (points <= self.length)]
        steps = np.diff(points)
        counts = np.maximum(1, np.ceil(steps * intervals / self.length - 1e-9)).astype(int)
        pieces = [points[i] + steps[i] * np.arange(count) / count for i, count in enumerate(counts)]
        return np.concatenate([*pieces, [self.length]])


def _quintic(s: FloatArray, points: FloatArray) -> PPoly:
    """The C⁴ quintic spline through ``points`` at ``s``, its third and fourth derivatives zero at
    both ends (with two points, the straight line; with fewer than six, a natural cubic), as
    piecewise polynomials (faster to evaluate than the B-spline)."""
    if len(s) == 2:
        spline = make_interp_spline(s, points, k=1)
    elif len(s) < 6:
        spline = make_interp_spline(s, points, k=3, bc_type="natural")
    else:
        ends = [(3, np.zeros(points.shape[1])), (4, np.zeros(points.shape[1]))]
        spline = make_interp_spline(s, points, k=5, bc_type=(ends, ends))
    # from_spline takes one coordinate at a time; the breakpoints are the same for all.
    parts = [PPoly.from_spline(BSpline(spline.t, spline.c[:, j], spline.k)) for j in range(points.shape[1])]
    return PPoly(np.stack([part.c for part in parts], axis=-1), parts[0].x)


class _ToppraPath(AbstractGeometricPath):  # type: ignore[misc]
    """A ``JointPath`` as toppra's geometric path."""

    def __init__(self, path: JointPath) -> None:
        self._path = path

    def __call__(self, path_positions: FloatArray | float, order: int = 0) -> FloatArray:
        return self._path(np.asarray(path_positions, dtype=float), order)

    @property
    def dof(self) -> int:
        return int(self._path.spline.c.shape[-1])

    @property
    def path_interval(self) -> FloatArray:
        return np.array([0.0, self._path.length])


class _ScaledVelocity(LinearConstraint):  # type: ignore[misc]
    """``|q' ṡ| <= k(s) · v``: a bound on ``x = ṡ²`` at each grid point."""

    def __init__(self, limits: FloatArray, speed: Callable[[FloatArray], FloatArray]) -> None:
        super().__init__()
        self.limits, self.speed, self.dof = limits, speed, len(limits)
        self._format_string = "    scaled joint velocity limits\n"

    def compute_constraint_params(self, path: AbstractGeometricPath, gridpoints: FloatArray) -> tuple:
        slope = np.abs(path(gridpoints, 1))
        allowed = self.limits[None, :] * self.speed(gridpoints)[:, None]
        x_max = np.min((allowed / np.maximum(slope, 1e-12)) ** 2, axis=1)
        return None, None, None, None, None, None, np.column_stack([np.zeros(len(x_max)), x_max])


class _ScaledAcceleration(LinearConstraint):  # type: ignore[misc]
    """``|q' u + q'' x| <= k(s)² · a``, each joint's row divided by its limit (so F and g are the
    same at every grid point), in toppra's interpolation discretisation."""

    def __init__(self, limits: FloatArray, speed: Callable[[FloatArray], FloatArray]) -> None:
        super().__init__()
        self.limits, self.speed, self.dof = limits, speed, len(limits)
        self.identical = True
        self.set_discretization_type(DiscretizationType.Interpolation)
        self._format_string = "    scaled joint acceleration limits\n"

    def compute_constraint_params(self, path: AbstractGeometricPath, gridpoints: FloatArray) -> tuple:
        allowed = self.limits[None, :] * (self.speed(gridpoints) ** 2)[:, None]
        a = path(gridpoints, 1) / allowed
        b = path(gridpoints, 2) / allowed
        dof = self.dof
        F = np.vstack([np.eye(dof), -np.eye(dof)])
        g = np.ones(2 * dof)
        return canlinear_colloc_to_interpolate(
            a, b, np.zeros_like(a), F, g, None, None, gridpoints, identical=True
        )


# --- time laws -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class ConstAccelLaw:
    """``s(t)`` with constant path acceleration ``u_i`` between grid points ``s_i`` reached at
    ``t_i`` with path velocity ``v_i`` (toppra's ``ParametrizeConstAccel``); held before 0 and
    after the end."""

    s: FloatArray  # (n,)
    t: FloatArray  # (n,)
    v: FloatArray  # (n,)
    u: FloatArray  # (n - 1,)
    area: FloatArray  # (n,): ∫_0^{t_i} s dt
    area2: FloatArray  # (n,): ∫_0^{t_i} ∫_0^t s

    @staticmethod
    def of(gridpoints: FloatArray, path_velocity: FloatArray) -> ConstAccelLaw:
        s = np.asarray(gridpoints, dtype=float)
        v = np.maximum(np.asarray(path_velocity, dtype=float), 0.0)
        ds = np.diff(s)
        dt = 2.0 * ds / np.maximum(v[1:] + v[:-1], 1e-12)
        u = (v[1:] ** 2 - v[:-1] ** 2) / (2.0 * ds)
        t = np.concatenate([[0.0], np.cumsum(dt)])
        area = np.concatenate([[0.0], np.cumsum(s[:-1] * dt + v[:-1] * dt**2 / 2 + u * dt**3 / 6)])
        pieces = area[:-1] * dt + s[:-1] * dt**2 / 2 + v[:-1] * dt**3 / 6 + u * dt**4 / 24
        return ConstAccelLaw(s, t, v, u, area, np.concatenate([[0.0], np.cumsum(pieces)]))

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def evaluate(self, times: FloatArray) -> FloatArray:
        """``∫∫s``, ``∫s``, ``s``, ``ṡ``, ``s̈`` at ``times`` (any real times), shape ``(5, n)``."""
        times = np.asarray(times, dtype=float)
        end = self.duration
        i = np.clip(np.searchsorted(self.t, times, side="right") - 1, 0, len(self.u) - 1)
        dt = np.clip(times, 0.0, end) - self.t[i]
        s0, v0, u = self.s[i], self.v[i], self.u[i]
        position = s0 + v0 * dt + u * dt**2 / 2
        velocity = v0 + u * dt
        area = self.area[i] + s0 * dt + v0 * dt**2 / 2 + u * dt**3 / 6
        area2 = self.area2[i] + self.area[i] * dt + s0 * dt**2 / 2 + v0 * dt**3 / 6 + u * dt**4 / 24
        before, after = times < 0.0, times > end
        late = np.maximum(times - end, 0.0)
        length = float(self.s[-1])
        area2 = np.where(
            before, 0.0, np.where(after, self.area2[-1] + self.area[-1] * late + length * late**2 / 2, area2)
        )
        area = np.where(before, 0.0, np.where(after, self.area[-1] + length * late, area))
        position = np.where(before, 0.0, np.where(after, length, position))
        velocity = np.where(before | after, 0.0, velocity)
        acceleration = np.where(before | after, 0.0, u)
        return np.stack([area2, area, position, velocity, acceleration])


@dataclass(frozen=True)
class AveragedLaw:
    """``ConstAccelLaw`` averaged over a trailing window ``tau``, then over one of ``tau2``: lasts
    ``duration + tau + tau2``. The first bounds the jerk (the spread of ``s̈`` over ``tau``); the
    second makes it continuous, so that TOPP-RA's chatter along a velocity limit (the path
    acceleration switching sign from one grid interval to the next) is smoothed away, and
    accelerations sampled at a controller's rate integrate to the velocities."""

    law: ConstAccelLaw
    tau: float
    tau2: float

    @property
    def duration(self) -> float:
        return self.law.duration + self.tau + self.tau2

    def evaluate(self, times: FloatArray) -> FloatArray:
        """``s, ṡ, s̈, s⃛`` at ``times``, shape ``(n, 4)``: second differences of ``∫∫s`` down to
        ``ṡ`` over the two windows."""
        t = np.asarray(times, dtype=float)
        n = len(t)
        # The four shifted evaluations in one call: numpy's overhead per call is what costs.
        shifted = self.law.evaluate(
            np.concatenate([t, t - self.tau, t - self.tau2, t - self.tau - self.tau2])
        )
        total = shifted[:4, :n] - shifted[:4, n : 2 * n] - shifted[:4, 2 * n : 3 * n] + shifted[:4, 3 * n :]
        return (total / (self.tau * self.tau2)).T

    def breakpoints(self) -> FloatArray:
        """Where ``s⃛`` may kink: the grid times, and the same a window, the other, and both later."""
        t = self.law.t
        return np.concatenate([t, t + self.tau, t + self.tau2, t + self.tau + self.tau2])


# --- a timed motion ------------------------------------------------------------------------------


@dataclass(frozen=True)
class TimedPath:
    """A ``JointPath`` played along an ``AveragedLaw``, ``stretch`` times slower. Implements the
    primitive's timed-piece interface: ``duration``, ``evaluate``, ``spans``, ``stretched``."""

    name: str
    path: JointPath
    law: AveragedLaw
    stretch: float = 1.0
    mark_times: tuple[float, ...] = field(default=())
    reverse: bool = False
    """Played backwards in time (``reversed``): the same limits hold, the velocities and jerks flip."""

    @property
    def duration(self) -> float:
        return self.law.duration * self.stretch

    @property
    def spans(self) -> list[tuple[str, float, float]]:
        """The named segments ``(name, t_start, t_end)`` in the motion's own time."""
        if self.reverse:
            return [(self.name, 0.0, self.duration)]
        times = self.mark_times or self._mark_times()
        starts = [0.0, *times[:-1]]
        return [
            (name, start * self.stretch, end * self.stretch)
            for (name, _, _), start, end in zip(self.path.marks, starts, times, strict=True)
        ]

    def _mark_times(self) -> tuple[float, ...]:
        """Times (unstretched) at which the averaged law reaches each mark."""
        times = self._times_at(np.array([end for _, end, _ in self.path.marks]))
        times[-1] = self.law.duration
        return tuple(float(t) for t in times)

    def _times_at(self, targets: FloatArray) -> FloatArray:
        """Times (unstretched) at which the averaged law reaches path positions ``targets``: read
        off a 1 ms grid, then Newton's steps on ``s_τ(t) = target``."""
        end = self.law.duration
        grid = np.append(np.arange(0.0, end, 1e-3), end)
        times = np.interp(targets, self.law.evaluate(grid)[:, 0], grid)
        for _ in range(3):
            state = self.law.evaluate(times)
            step = (state[:, 0] - targets) / np.maximum(state[:, 1], 1e-9)
            times = np.clip(times - np.clip(step, -1e-3, 1e-3), 0.0, end)
        return times

    def evaluate(self, times: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Positions, velocities, accelerations and jerks ``(n, dof)`` at times from the motion's start."""
        return self._evaluate(times)[1:]

    def _evaluate(
        self, times: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """``evaluate``, with the path positions ``s`` first."""
        local = np.asarray(times, dtype=float) / self.stretch
        if self.reverse:
            local = self.law.duration - local
        law = self.law.evaluate(local)
        s, sd, sdd, sddd = law[:, 0], law[:, 1], law[:, 2], law[:, 3]
        if self.reverse:  # d/dt of s(T - t) flips the odd derivatives
            sd, sddd = -sd, -sddd
        s = np.clip(s, 0.0, self.path.length)
        d1, d2, d3 = self.path(s, 1), self.path(s, 2), self.path(s, 3)
        velocities = d1 * sd[:, None]
        accelerations = d2 * (sd**2)[:, None] + d1 * sdd[:, None]
        jerks = d3 * (sd**3)[:, None] + 3 * d2 * (sd * sdd)[:, None] + d1 * sddd[:, None]
        k = self.stretch
        return s, self.path(s), velocities / k, accelerations / k**2, jerks / k**3

    def stretched(self, factor: float) -> TimedPath:
        return replace(self, stretch=self.stretch * factor)

    def reversed(self, name: str) -> TimedPath:
        """This motion played backwards, as one segment ``name`` (time-optimal backwards too: the
        limits are symmetric)."""
        return replace(self, name=name, reverse=not self.reverse)

    def check_times(self, rate_hz: float) -> FloatArray:
        """Where limits are checked: ``CHECK_OVERSAMPLING`` times every ``1 / rate_hz`` (so a
        sampling at ``rate_hz`` of any phase sees nothing worse), and on both sides of each jerk
        breakpoint: the averaged law's, and where the path's third derivative jumps (its knots)."""
        end = self.law.duration
        regular = np.append(np.arange(0.0, end, 1.0 / (CHECK_OVERSAMPLING * rate_hz)), end)
        kinks = np.concatenate([self.law.breakpoints(), self._times_at(self.path.knots)])
        kinks = np.concatenate([kinks + 1e-9, kinks - 1e-9])
        return np.sort(np.concatenate([regular, kinks[(kinks > 0.0) & (kinks < end)]])) * self.stretch


def time_optimal(
    path: JointPath,
    limits: Limits,
    intervals: int = GRID_INTERVALS,
    widen: float = 0.0,
) -> ConstAccelLaw:
    """TOPP-RA's time-optimal, rest-to-rest time law of ``path`` under the velocity and
    acceleration limits scaled by each mark's speed (the least within ``widen`` of a point: a law
    averaged afterwards lags by up to that much). TOPP-RA holds them at its grid points; where
    the constant-acceleration law overshoots them between two (checked at each interval's
    quarter points), those intervals are split in four and TOPP-RA runs again, once. Raises
    ``RuntimeError`` if toppra fails on every grid of ``RETRY_SCALES``."""
    for attempt, scale in enumerate(RETRY_SCALES):
        grid = path.grid(round(intervals * scale))
        try:
            law = _toppra(path, limits, grid, widen)
            break
        except RuntimeError:
            # toppra's solver fails now and then on one grid ("not controllable") and not on the
            # next: try a slightly different one.
            if attempt == len(RETRY_SCALES) - 1:
                raise
    inner = grid[:-1, None] + np.diff(grid)[:, None] * np.array([0.25, 0.5, 0.75])[None, :]
    use = _acceleration_use(path, law, limits, inner.ravel(), widen).reshape(inner.shape)
    over = use.max(axis=1) > 1.002
    if not over.any():
        return law
    try:
        return _toppra(path, limits, np.unique(np.concatenate([grid, inner[over].ravel()])), widen)
    except RuntimeError:
        return law  # the refined grid failed: the first law, which the final checks will stretch


def _toppra(path: JointPath, limits: Limits, grid: FloatArray, widen: float) -> ConstAccelLaw:
    import toppra.algorithm

    def speed(s: FloatArray) -> FloatArray:
        return path.speed_at(s, widen)

    constraints = [
        _ScaledVelocity(limits.velocity, speed),
        _ScaledAcceleration(limits.acceleration, speed),
    ]
    instance = toppra.algorithm.TOPPRA(
        constraints, _ToppraPath(path), gridpoints=grid, solver_wrapper="seidel"
    )
    _, path_velocity, _, _ = instance.compute_parameterization(0.0, 0.0, return_data=True)
    if path_velocity is None:
        raise RuntimeError(f"TOPP-RA failed: {instance.problem_data.return_code}")
    return ConstAccelLaw.of(grid, np.asarray(path_velocity, dtype=float))


def _acceleration_use(
    path: JointPath, law: ConstAccelLaw, limits: Limits, s: FloatArray, widen: float
) -> FloatArray:
    """``max |q' u + q'' ṡ²| / (k² a)`` over the joints at path positions ``s`` of ``law``."""
    i = np.clip(np.searchsorted(law.s, s, side="right") - 1, 0, len(law.u) - 1)
    x = law.v[i] ** 2 + 2.0 * law.u[i] * (s - law.s[i])
    acceleration = path(s, 1) * law.u[i][:, None] + path(s, 2) * np.maximum(x, 0.0)[:, None]
    allowed = limits.acceleration[None, :] * (path.speed_at(s, widen) ** 2)[:, None]
    return np.max(np.abs(acceleration) / allowed, axis=1)


def limit_use(timed: TimedPath, limits: Limits, rate_hz: float) -> tuple[float, float, float]:
    """Worst ``|q̇|``, ``|q̈|``, ``|q⃛|`` as fractions of ``limits`` scaled by each point's speed
    (``k``, ``k²``, ``k³``), on ``check_times``."""
    times = timed.check_times(rate_hz)
    s, _, velocities, accelerations, jerks = timed._evaluate(times)
    k = timed.path.speed_at(s)[:, None]
    return (
        float(np.max(np.abs(velocities) / (k * limits.velocity))),
        float(np.max(np.abs(accelerations) / (k**2 * limits.acceleration))),
        float(np.max(np.abs(jerks) / (k**3 * limits.jerk))),
    )


def time_path(
    name: str, path: JointPath, limits: Limits, margin: float, check_rate_hz: float, ceiling: float = 0.995
) -> TimedPath:
    """``path`` timed as the module's docstring says: TOPP-RA within ``margin`` of the velocity and
    acceleration limits, the time law averaged over a window that bounds jerk within ``margin`` of
    its limits, then stretched until everything sampled at ``check_rate_hz`` (and at each jerk
    breakpoint) is within ``ceiling`` of the full limits."""
    target = limits.scaled(margin)
    speeds = [speed for *_, speed in path.marks]
    tau = 2.0 * float(np.max(target.acceleration / target.jerk)) / min(speeds)
    tau2 = 2.0 * tau  # smooths the jerk, and TOPP-RA's chatter, without adding to its bound
    # The averaged law lags TOPP-RA's by up to 2τ: at a segment's start it may still move as fast
    # as before it, so a slower segment's limits are applied from as far before it as the path
    # goes in τ at the fastest the velocity limits allow there (with a fifth to spare).
    widen = 0.0
    if len(set(speeds)) > 1:
        starts = np.array([end for _, end, _ in path.marks[:-1]])
        fastest = np.min(target.velocity[None, :] / np.maximum(np.abs(path(starts, 1)), 1e-9), axis=1)
        widen = 1.2 * (tau + tau2) * float(fastest.max())
    law = time_optimal(path, target, widen=widen)
    timed = TimedPath(name, path, AveragedLaw(law, tau, tau2))
    velocity, acceleration, jerk = limit_use(timed, limits, check_rate_hz)
    for _ in range(WINDOW_GROWTH):
        if jerk <= margin:
            break
        # The q' s⃛ term falls as 1/τ; the curvature terms do not: grow by the excess and look again.
        tau *= jerk / margin
        timed = TimedPath(name, path, AveragedLaw(law, tau, tau2))
        velocity, acceleration, jerk = limit_use(timed, limits, check_rate_hz)
    factor = max(velocity, math.sqrt(acceleration), jerk ** (1 / 3)) / ceiling
    if factor > 1.0:
        timed = timed.stretched(factor)
    return replace(timed, mark_times=timed._mark_times())


def time_optimal_bound(path: JointPath, limits: Limits) -> ConstAccelLaw:
    """The time-optimal law of ``path`` under the full velocity and acceleration limits alone (no
    jerk limit, no margin), on a fine grid: the lower bound the benchmark compares with."""
    return time_optimal(path, limits, BOUND_GRID_INTERVALS)
