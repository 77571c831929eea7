"""Tests of the Panda motion backend: kinematics, IK, the pick-and-place primitive and its timing."""

from __future__ import annotations

import math
import typing

import numpy as np
import pydantic
import pytest

from pickgraph.plugins.motion import MotionError, PandaPickAndPlace, SampledTrajectory, check_trajectory
from pickgraph.plugins.motion.clearance import PANDA_COVER
from pickgraph.plugins.motion.kinematics import (
    ACCELERATION_LIMITS,
    CAPSULES,
    FINGER_BOXES,
    JERK_LIMITS,
    LINK_NAMES,
    Q_MAX,
    Q_MIN,
    READY,
    VELOCITY_LIMITS,
    forward_kinematics,
    jacobian,
    solve_ik,
)
from pickgraph.plugins.motion.pick_and_place import RELEASE_DROP
from pickgraph.proto.geometry import matrix_to_quaternion, quaternion_to_matrix, yaw_quaternion
from pickgraph.proto.motion import FailureCode, JointTrajectory, MotionFailure, MotionRequest
from tests.clearance_check import crowded_request, independent_clearance, settled_clearance

TABLE_Z = 0.2
CUBE = 0.02
FAILURE_CODES = set(typing.get_args(FailureCode))


# --- an independent Panda model, straight from Franka's modified DH table --------------------------

DH_TABLE = [  # (a, d, alpha) of joints 1..7, then the flange
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -math.pi / 2),
    (0.0, 0.316, math.pi / 2),
    (0.0825, 0.0, math.pi / 2),
    (-0.0825, 0.384, -math.pi / 2),
    (0.0, 0.0, math.pi / 2),
    (0.088, 0.0, math.pi / 2),
    (0.0, 0.107, 0.0),
]


def _rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _translate(x: float = 0.0, z: float = 0.0) -> np.ndarray:
    transform = np.eye(4)
    transform[0, 3], transform[2, 3] = x, z
    return transform


def reference_tcp(q: np.ndarray) -> np.ndarray:
    transform = np.eye(4)
    for (a, d, alpha), theta in zip(DH_TABLE, [*q, 0.0], strict=True):
        transform = transform @ _rot_x(alpha) @ _translate(x=a) @ _rot_z(theta) @ _translate(z=d)
    return transform @ _rot_z(-math.pi / 4) @ _translate(z=0.1034)


# --- helpers -------------------------------------------------------------------------------------


def stack_z(cubes_below: int) -> float:
    """Centre height of a cube resting on ``cubes_below`` others on the table."""
    return TABLE_Z + CUBE / 2 + CUBE * cubes_below


def random_request(rng: np.random.Generator, start: np.ndarray = READY) -> MotionRequest:
    """A pick from the top of a 1-4 cube stack to the top of a 0-3 cube stack, other stacks around."""
    pick_height = int(rng.integers(1, 5))
    place_below = int(rng.integers(0, 4))
    obstacles = []
    for _ in range(int(rng.integers(0, 4))):
        x, y = rng.uniform(0.3, 0.7), rng.uniform(-0.2, 0.2)
        obstacles += [(x, y, stack_z(level)) for level in range(int(rng.integers(1, 5)))]
    return MotionRequest(
        pick={
            "position": (rng.uniform(0.3, 0.7), rng.uniform(-0.2, 0.2), stack_z(pick_height - 1)),
            "orientation": yaw_quaternion(rng.uniform(-math.pi, math.pi)),
        },
        place={
            "position": (rng.uniform(0.3, 0.7), rng.uniform(-0.2, 0.2), stack_z(place_below)),
            "orientation": yaw_quaternion(rng.uniform(-math.pi, math.pi)),
        },
        joint_positions=start.tolist(),
        gripper_width=float(rng.uniform(0.0, 0.08)),
        obstacles=obstacles,
    )


def quarter_turn_yaw_error(rotation: np.ndarray, yaw: float) -> float:
    """How far the TCP's yaw is from ``yaw`` modulo 90° (the cube's symmetry), in rad."""
    difference = math.atan2(rotation[1, 0], rotation[0, 0]) - yaw
    return abs((difference + math.pi / 4) % (math.pi / 2) - math.pi / 4)


def assert_within_limits(samples: SampledTrajectory) -> None:
    tolerance = 1e-6
    assert np.all(np.diff(samples.times) > 0)
    assert np.max(np.diff(samples.times)) <= 1e-3 + 1e-9  # the checks below are dense: >= 1 kHz
    assert np.all(samples.positions >= Q_MIN - tolerance) and np.all(samples.positions <= Q_MAX + tolerance)
    assert np.max(np.abs(samples.velocities) / VELOCITY_LIMITS) <= 1 + tolerance
    assert np.max(np.abs(samples.accelerations) / ACCELERATION_LIMITS) <= 1 + tolerance
    assert np.max(np.abs(samples.jerks) / JERK_LIMITS) <= 1 + tolerance
    assert np.min(samples.tcp_poses[:, 2, 3]) >= TABLE_Z - tolerance


def tcp_during(samples: SampledTrajectory, name: str) -> np.ndarray:
    segment = samples.segment(name)
    mask = (samples.times >= segment.t_start) & (samples.times <= segment.t_end)
    return samples.tcp_poses[mask]


@pytest.fixture(scope="module")
def planner() -> PandaPickAndPlace:
    return PandaPickAndPlace(table_z=TABLE_Z, cube_size=CUBE, sample_rate_hz=1000.0)


# --- kinematics ----------------------------------------------------------------------------------


def test_forward_kinematics_matches_the_dh_table() -> None:
    rng = np.random.default_rng(0)
    configurations = np.vstack([np.zeros(7), READY, rng.uniform(Q_MIN, Q_MAX, (20, 7))])
    batched = forward_kinematics(configurations)
    for q, pose in zip(configurations, batched, strict=True):
        np.testing.assert_allclose(pose, reference_tcp(q), atol=1e-12)


def test_ready_pose_points_the_fingers_down_in_front_of_the_robot() -> None:
    pose = forward_kinematics(READY)
    # Franka's documented end-effector position in the ready pose, with its hand.
    np.testing.assert_allclose(pose[:3, 3], [0.3069, 0.0, 0.4869], atol=1e-4)
    np.testing.assert_allclose(pose[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-9)
    # q = 0: the arm straight up, the hand pointing down from the a7 = 0.088 m offset.
    np.testing.assert_allclose(
        forward_kinematics(np.zeros(7))[:3, 3], [0.088, 0.0, 0.333 + 0.316 + 0.384 - 0.2104], atol=1e-12
    )


def test_jacobian_matches_finite_differences() -> None:
    q = np.array([0.3, -0.5, 0.2, -2.0, 0.4, 1.8, -0.6])
    _, jac = jacobian(q)
    step = 1e-6
    for joint in range(7):
        dq = np.zeros(7)
        dq[joint] = step
        plus, minus = forward_kinematics(q + dq), forward_kinematics(q - dq)
        np.testing.assert_allclose((plus[:3, 3] - minus[:3, 3]) / (2 * step), jac[:3, joint], atol=1e-6)
        spin = (plus[:3, :3] - minus[:3, :3]) / (2 * step) @ forward_kinematics(q)[:3, :3].T  # [w]x
        np.testing.assert_allclose([spin[2, 1], spin[0, 2], spin[1, 0]], jac[3:, joint], atol=1e-6)


def test_inverse_kinematics_round_trips_random_reachable_poses() -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        q_true = rng.uniform(Q_MIN + 0.2, Q_MAX - 0.2)
        target = forward_kinematics(q_true)
        seed = np.clip(q_true + rng.normal(0.0, 0.3, 7), Q_MIN, Q_MAX)
        q = solve_ik(target, seed)
        assert np.all(q >= Q_MIN) and np.all(q <= Q_MAX)
        np.testing.assert_allclose(forward_kinematics(q), target, atol=1e-4)


def test_inverse_kinematics_refuses_an_unreachable_pose() -> None:
    target = forward_kinematics(READY)
    target[:3, 3] = [2.0, 0.0, 0.5]
    with pytest.raises(MotionError) as refusal:
        solve_ik(target, READY)
    assert refusal.value.code == "unreachable"


def test_quaternions_round_trip_through_matrices() -> None:
    rng = np.random.default_rng(2)
    quaternions = rng.normal(size=(200, 4))
    quaternions /= np.linalg.norm(quaternions, axis=1, keepdims=True)
    quaternions[:3] = [[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]  # half turns: w = 0
    back = matrix_to_quaternion(quaternion_to_matrix(quaternions))
    same_rotation = np.abs(np.sum(back * quaternions, axis=1))
    np.testing.assert_allclose(same_rotation, 1.0, atol=1e-9)


# --- the primitive -------------------------------------------------------------------------------


def test_100_random_pick_and_places_stay_within_the_limits(planner: PandaPickAndPlace) -> None:
    rng = np.random.default_rng(3)
    refusals: dict[str, int] = {}
    lift = np.array([0.0, 0.0, planner.grasp_lift])
    for _ in range(100):
        request = random_request(rng)
        try:
            samples = planner.plan_samples(request)
        except MotionError as refusal:
            assert refusal.code in FAILURE_CODES
            refusals[refusal.code] = refusals.get(refusal.code, 0) + 1
            continue
        assert_within_limits(samples)
        grasp = tcp_during(samples, "close")
        np.testing.assert_allclose(
            grasp[:, :3, 3], np.broadcast_to(request.pick.position + lift, (len(grasp), 3)), atol=1e-3
        )
        release = tcp_during(samples, "open")
        np.testing.assert_allclose(
            release[:, :3, 3],
            np.broadcast_to(request.place.position + lift + (0, 0, RELEASE_DROP), (len(release), 3)),
            atol=1e-3,
        )
        # The held cube's bottom clears every stack during the transfer.
        tallest = max([z + CUBE / 2 for *_, z in request.obstacles] + [request.place.position[2] - CUBE / 2])
        held_bottom = np.min(tcp_during(samples, "transfer")[:, 2, 3]) - planner.grasp_lift - CUBE / 2
        assert held_bottom >= tallest + planner.clearance - 1e-3
    # Everything in the workspace is reachable top-down; the stacks of these requests stand anywhere,
    # some next to the pick or the goal, where the hand cannot pass: only those are refused.
    assert sum(n for code, n in refusals.items() if code != "no_clearance") <= 1, refusals
    assert refusals.get("no_clearance", 0) <= 20, refusals


def test_consecutive_plans_do_not_drift_into_the_joint_limits(planner: PandaPickAndPlace) -> None:
    rng = np.random.default_rng(4)
    q = READY
    planned = 0
    for _ in range(60):
        try:
            samples = planner.plan_samples(random_request(rng, start=q))
        except MotionError as refusal:
            assert refusal.code == "no_clearance"
            continue
        np.testing.assert_allclose(samples.positions[0], q, atol=1e-9)  # starts where the arm is
        q = samples.positions[-1]
        planned += 1
    assert planned >= 50


def test_replayed_trajectory_is_consistent_and_grasps_at_the_cube(planner: PandaPickAndPlace) -> None:
    request = MotionRequest(
        pick={"position": (0.45, -0.12, stack_z(2)), "orientation": yaw_quaternion(0.7)},
        place={"position": (0.62, 0.15, stack_z(1)), "orientation": yaw_quaternion(-2.2)},
        joint_positions=READY.tolist(),
        gripper_width=0.0,
        obstacles=[(0.45, -0.12, stack_z(0)), (0.45, -0.12, stack_z(1)), (0.62, 0.15, stack_z(0))],
    )
    # Through the wire format and back, as a client would receive it.
    trajectory = JointTrajectory.model_validate_json(planner.plan(request).model_dump_json())
    times = np.asarray(trajectory.times)
    positions, velocities = np.asarray(trajectory.positions), np.asarray(trajectory.velocities)
    accelerations = np.asarray(trajectory.accelerations)
    dt = np.diff(times)[:, None]
    # Velocities integrate to the positions (the whole way, so errors would accumulate).
    integrated = positions[0] + np.cumsum(0.5 * dt * (velocities[1:] + velocities[:-1]), axis=0)
    np.testing.assert_allclose(integrated, positions[1:], atol=1e-4)
    # Accelerations integrate to the velocities step by step: a jerk jump inside a step costs the
    # trapezoid rule up to dt²/8 · |jump| (doubled here for the path's curvature terms), and the
    # jerk's change between jumps dt³/12 · |snap|, well under 0.1 mrad/s a step at 1 kHz.
    jumps = np.abs(np.diff(np.asarray(trajectory.jerks), axis=0))
    trapezoid_error = np.abs(
        velocities[1:] - velocities[:-1] - 0.5 * dt * (accelerations[1:] + accelerations[:-1])
    )
    assert np.all(trapezoid_error <= 0.25 * dt**2 * jumps + 1e-4)
    np.testing.assert_allclose(forward_kinematics(positions)[:, :3, 3], trajectory.tcp_positions, atol=1e-9)
    assert check_trajectory(trajectory, TABLE_Z).ok

    names = [segment.name for segment in trajectory.segments]
    assert names == ["pre_grasp", "descend", "close", "lift", "transfer", "descend_place", "open", "retreat"]
    assert all(
        a.t_end == b.t_start for a, b in zip(trajectory.segments, trajectory.segments[1:], strict=False)
    )
    assert trajectory.segments[-1].t_end == pytest.approx(trajectory.duration)

    def tcp_at(t: float) -> tuple[np.ndarray, np.ndarray]:
        index = int(np.argmin(np.abs(times - t)))
        rotation = quaternion_to_matrix(np.asarray(trajectory.tcp_quaternions[index]))
        return np.asarray(trajectory.tcp_positions[index]), rotation

    close = [command for command in trajectory.gripper if command.force is not None]
    opens = [command for command in trajectory.gripper if command.force is None]
    assert len(close) == 1 and close[0].width <= CUBE
    # The fingers start closing as the hand arrives: within grasp_lead above the grasp, on the
    # last stretch of the descent, and the arm holds still gripper_time from then.
    arrival = trajectory.segment("close").t_start
    assert trajectory.segment("descend").t_start < close[0].t <= arrival
    height = tcp_at(close[0].t)[0][2] - tcp_at(arrival)[0][2]
    assert 0.0 <= height <= planner.grasp_lead + 2e-4
    assert trajectory.segment("close").t_end - close[0].t == pytest.approx(planner.grasp_time, abs=2e-3)
    # The arm lifts away once the fingers are off the placed cube's faces, not once fully open.
    assert trajectory.segment("open").t_end - opens[1].t == pytest.approx(planner.release_time, abs=2e-3)
    assert opens[0].t == 0.0 and opens[0].width > CUBE  # open before reaching the cube
    release = [command for command in opens if command.t > close[0].t]
    assert len(release) == 1 and release[0].t == pytest.approx(trajectory.segment("open").t_start)

    for t, pose, yaw, drop in (
        (arrival, request.pick, 0.7, 0.0),
        (release[0].t, request.place, -2.2, RELEASE_DROP),
    ):
        position, rotation = tcp_at(t)
        np.testing.assert_allclose(
            position, np.add(pose.position, (0, 0, planner.grasp_lift + drop)), atol=1e-3
        )
        np.testing.assert_allclose(rotation[:, 2], [0.0, 0.0, -1.0], atol=1e-3)  # top-down
        assert quarter_turn_yaw_error(rotation, yaw) < 1e-3
    # The arm holds still while the fingers work.
    for name in ("close", "open"):
        segment = trajectory.segment(name)
        inside = (times > segment.t_start) & (times < segment.t_end)
        assert np.all(velocities[inside] == 0.0)


def test_cartesian_segments_are_straight(planner: PandaPickAndPlace) -> None:
    """The descents, the lift, the retreat and the transfer are straight lines, top-down; where a
    TOPP-RA motion goes on without stopping (the tops of the lift and of the descent onto the goal)
    the corner is rounded inside it: within ``blend`` of the corner, never above the transfer."""
    rng = np.random.default_rng(5)
    for _ in range(20):
        request = random_request(rng).model_copy(update={"obstacles": []})
        samples = planner.plan_samples(request)
        transfer_z = tcp_during(samples, "transfer")[0, 2, 3]
        for name, pose in (
            ("descend", request.pick),
            ("lift", request.pick),
            ("descend_place", request.place),
            ("retreat", request.place),
        ):
            path = tcp_during(samples, name)
            offset = np.linalg.norm(path[:, :2, 3] - np.asarray(pose.position[:2]), axis=1)
            straight = path[:, 2, 3] < transfer_z - planner.blend - 1e-3
            assert np.all(offset[straight] < 1e-3), name
            assert np.all(offset <= planner.blend + 1e-3) and np.all(path[:, 2, 3] <= transfer_z + 1e-3), name
            np.testing.assert_allclose(
                path[:, :3, 2], np.broadcast_to([0.0, 0.0, -1.0], (len(path), 3)), atol=1e-3
            )
        transfer = tcp_during(samples, "transfer")[:, :3, 3]
        start, end = np.asarray(request.pick.position[:2]), np.asarray(request.place.position[:2])
        direction = (end - start) / np.linalg.norm(end - start)
        offsets = transfer[:, :2] - start
        off_line = offsets[:, 0] * direction[1] - offsets[:, 1] * direction[0]
        assert np.max(np.abs(off_line)) < 1e-3
        assert np.ptp(transfer[:, 2]) < 1e-3


def test_wrist_angle_is_the_one_farthest_from_the_joint_limits(planner: PandaPickAndPlace) -> None:
    rng = np.random.default_rng(6)
    for _ in range(20):
        # Nothing in the way: the first wrist angle tried (the farthest from its limits) is clear.
        samples = planner.plan_samples(random_request(rng).model_copy(update={"obstacles": []}))
        segment = samples.segment("descend")
        inside = (samples.times >= segment.t_start) & (samples.times <= segment.t_end)
        wrist = samples.positions[inside, 6]

        def margin(path: np.ndarray) -> float:
            return float(np.min(np.minimum(path - Q_MIN[6], Q_MAX[6] - path)))

        chosen = margin(wrist)
        for quarter_turns in (-3, -2, -1, 1, 2, 3):
            assert chosen >= margin(wrist + quarter_turns * math.pi / 2) - 1e-9


def test_a_moved_robot_base_still_grasps_in_the_world_frame() -> None:
    planner = PandaPickAndPlace(sample_rate_hz=1000.0)
    yaw = math.pi / 2  # the robot stands at y = -0.5 facing +y, the table in front of it
    request = MotionRequest(
        pick={"position": (0.1, -0.05, stack_z(0)), "orientation": yaw_quaternion(0.3)},
        place={"position": (-0.1, 0.1, stack_z(0)), "orientation": yaw_quaternion(0.0)},
        joint_positions=READY.tolist(),
        gripper_width=0.08,
        base_pose={"position": (0.0, -0.5, 0.0), "orientation": yaw_quaternion(yaw)},
    )
    samples = planner.plan_samples(request)
    assert_within_limits(samples)
    lift = (0.0, 0.0, planner.grasp_lift)
    np.testing.assert_allclose(
        tcp_during(samples, "close")[0, :3, 3], np.add(request.pick.position, lift), atol=1e-3
    )
    drop = (0.0, 0.0, planner.grasp_lift + RELEASE_DROP)
    np.testing.assert_allclose(
        tcp_during(samples, "open")[0, :3, 3], np.add(request.place.position, drop), atol=1e-3
    )


def test_the_slow_segments_are_slower() -> None:
    """A segment at speed ``k`` keeps within ``k`` of the velocity limits, ``k²`` of the
    acceleration limits and ``k³`` of the jerk limits, and so takes longer; with the double-S
    (every segment from rest to rest) a quarter of the speed plays it exactly four times slower."""
    request = MotionRequest(
        pick={"position": (0.5, 0.0, stack_z(0))},
        place={"position": (0.4, 0.1, stack_z(0))},
        joint_positions=READY.tolist(),
        gripper_width=0.08,
    )
    for timing in ("toppra", "double_s"):
        options = {"timing": timing, "sample_rate_hz": 1000.0}
        slow = PandaPickAndPlace(speed={"descend": 0.25, "lift": 0.25}, **options).plan_samples(request)
        fast = PandaPickAndPlace(speed={"descend": 1.0}, **options).plan_samples(request)
        for name in ("descend", "lift"):
            slow_span, fast_span = slow.segment(name), fast.segment(name)
            ratio = (slow_span.t_end - slow_span.t_start) / (fast_span.t_end - fast_span.t_start)
            if timing == "double_s":
                assert ratio == pytest.approx(4.0, rel=1e-6)
            else:
                assert ratio > 3.0, (name, ratio)
            inside = slow.during(name)
            assert np.max(np.abs(slow.velocities[inside]) / VELOCITY_LIMITS) <= 0.25 + 1e-6
            assert np.max(np.abs(slow.accelerations[inside]) / ACCELERATION_LIMITS) <= 0.25**2 + 1e-6
            assert np.max(np.abs(slow.jerks[inside]) / JERK_LIMITS) <= 0.25**3 + 1e-6


@pytest.mark.parametrize(
    ("changes", "code"),
    [
        ({"joint_positions": [0.0] * 6}, "invalid_request"),
        ({"joint_positions": [0.0, 0.0, 0.0, 0.5, 0.0, 1.0, 0.0]}, "joint_limits"),  # q4 must be < -0.07
        ({"pick": {"position": (0.5, 0.0, 0.15)}}, "invalid_request"),  # below the table
        ({"pick": {"position": (0.5, 0.0, 0.21), "orientation": (0.92, 0.38, 0.0, 0.0)}}, "invalid_request"),
        ({"place": {"position": (1.5, 0.0, 0.21)}}, "unreachable"),
    ],
)
def test_impossible_requests_are_refused_with_a_reason(changes: dict, code: str) -> None:
    fields = {
        "pick": {"position": (0.5, 0.0, stack_z(0))},
        "place": {"position": (0.4, 0.1, stack_z(0))},
        "joint_positions": READY.tolist(),
        "gripper_width": 0.08,
    }
    with pytest.raises(MotionError) as refusal:
        PandaPickAndPlace().plan(MotionRequest(**{**fields, **changes}))
    assert refusal.value.code == code
    failure = MotionFailure(code=refusal.value.code, message=refusal.value.message)
    assert MotionFailure.model_validate_json(failure.model_dump_json()) == failure


def test_check_trajectory_notices_a_violation(planner: PandaPickAndPlace) -> None:
    trajectory = PandaPickAndPlace().plan(random_request(np.random.default_rng(7)))
    assert check_trajectory(trajectory).ok
    too_fast = trajectory.model_copy(
        update={"velocities": (np.asarray(trajectory.velocities) * 1.1).tolist()}
    )
    assert not check_trajectory(too_fast).ok
    over = 1.01 / check_trajectory(trajectory).jerk_ratio  # just past the limit
    jerky = trajectory.model_copy(update={"jerks": (np.asarray(trajectory.jerks) * over).tolist()})
    assert not check_trajectory(jerky).ok
    # Without jerks in the message, the check differentiates the accelerations: an average of the
    # jerk over each sample step, so within the limit wherever the jerk is.
    differenced = check_trajectory(trajectory.model_copy(update={"jerks": []})).jerk_ratio
    assert 0.2 < differenced <= 1.0 + 1e-9
    stepped = np.asarray(trajectory.accelerations)
    stepped[len(stepped) // 2 :] += 1.0  # an acceleration step: unbounded jerk
    assert not check_trajectory(
        trajectory.model_copy(update={"jerks": [], "accelerations": stepped.tolist()})
    ).ok
    too_low = trajectory.model_copy(
        update={"tcp_positions": [(x, y, z - 0.2) for x, y, z in trajectory.tcp_positions]}
    )
    assert not check_trajectory(too_low).ok


def test_messages_are_strict() -> None:
    fields = {
        "pick": {"position": (0.5, 0.0, 0.21)},
        "place": {"position": (0.4, 0.1, 0.21)},
        "joint_positions": READY.tolist(),
        "gripper_width": 0.08,
    }
    request = MotionRequest(**fields)
    assert request.protocol == "pickgraph/1"
    assert MotionRequest.model_validate_json(request.model_dump_json()) == request
    with pytest.raises(pydantic.ValidationError):
        MotionRequest(**fields, colour="red")
    with pytest.raises(pydantic.ValidationError):
        MotionRequest(**fields, protocol="pickgraph/0")
    with pytest.raises(pydantic.ValidationError):
        MotionRequest(
            **{**fields, "pick": {"position": (0.5, 0.0, 0.21), "orientation": (2.0, 0.0, 0.0, 0.0)}}
        )


# --- jerk, and keeping clear -----------------------------------------------------------------------


def test_trajectories_keep_every_limit_at_1khz_jerk_included(planner: PandaPickAndPlace) -> None:
    """Jerk as planned, and as the finite difference of the 1 kHz accelerations (what a robot
    controller sees), within Franka's limits; acceleration is continuous across segment ends."""
    rng = np.random.default_rng(8)
    for _ in range(10):
        samples = planner.plan_samples(random_request(rng).model_copy(update={"obstacles": []}))
        assert_within_limits(samples)
        # No acceleration step anywhere, segment ends included: |Δa| / dt within the jerk limits.
        differenced = np.diff(samples.accelerations, axis=0) / np.diff(samples.times)[:, None]
        assert np.max(np.abs(differenced) / JERK_LIMITS) <= 1 + 1e-6


def test_the_sphere_cover_holds_the_collision_model() -> None:
    """Every point of every capsule and finger box lies inside one of the planner's spheres, so a
    clearance measured on the spheres is never more than the model's."""
    rng = np.random.default_rng(9)
    for capsule in CAPSULES:
        start, end = capsule.ends()
        link = LINK_NAMES.index(capsule.link)
        mine = PANDA_COVER.link == link
        along = rng.uniform(0.0, 1.0, (400, 1))
        direction = rng.normal(size=(400, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        points = (
            start
            + along * (end - start)
            + capsule.radius * rng.uniform(0, 1, (400, 1)) ** (1 / 3) * direction
        )
        gaps = (
            np.linalg.norm(points[:, None, :] - PANDA_COVER.centres[mine][None], axis=-1)
            - PANDA_COVER.radii[mine]
        )
        assert np.all(gaps.min(axis=1) <= 1e-12), capsule
    for box in FINGER_BOXES:
        link = LINK_NAMES.index(box.link)
        mine = PANDA_COVER.link == link
        corners = rng.uniform(-1, 1, (400, 3)) * box.half_size
        c, s = math.cos(box.roll), math.sin(box.roll)
        points = corners @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]]).T + box.centre
        gaps = (
            np.linalg.norm(points[:, None, :] - PANDA_COVER.centres[mine][None], axis=-1)
            - PANDA_COVER.radii[mine]
        )
        assert np.all(gaps.min(axis=1) <= 1e-12), box


def test_crowded_requests_are_planned_clear_or_refused_with_no_clearance() -> None:
    """Neighbouring stacks 5-8 cm from the pick and the goal, up to 4 high, every cube at its own yaw:
    checked independently against Franka's capsules and finger boxes, no planned motion comes within
    1 cm of a cube but the picked one (1 mm of the cubes under the pick and the goal). The benchmark
    runs 1000 of these (benchmarks/bench_motion.py); this runs 25."""
    planner = PandaPickAndPlace(table_z=TABLE_Z, cube_size=CUBE)
    rng = np.random.default_rng(10)
    planned = refused = 0
    for _ in range(25):
        request = crowded_request(rng)
        try:
            margin = settled_clearance(request, planner)
        except MotionError as refusal:
            assert refusal.code == "no_clearance", refusal
            assert refusal.entity in [*request.obstacle_ids, "the cube just placed"]
            refused += 1
            continue
        assert margin >= 0.0
        planned += 1
    assert planned >= 8 and refused >= 1, (planned, refused)


def _ring(centre: tuple[float, float], distance: float, height: int) -> list[tuple[float, float, float]]:
    """Stacks of ``height`` at ``distance`` on the four sides of ``centre``."""
    return [
        (centre[0] + dx, centre[1] + dy, stack_z(level))
        for dx, dy in ((distance, 0), (-distance, 0), (0, distance), (0, -distance))
        for level in range(height)
    ]


def test_a_cube_walled_in_by_tall_stacks_is_refused_naming_a_neighbour() -> None:
    neighbours = _ring((0.5, 0.0), 0.05, 4)
    request = MotionRequest(
        pick={"position": (0.5, 0.0, stack_z(0))},
        place={"position": (0.4, 0.15, stack_z(0))},
        joint_positions=READY.tolist(),
        gripper_width=0.08,
        obstacles=[(0.5, 0.0, stack_z(0)), *neighbours],
        obstacle_ids=["picked", *(f"n{k}" for k in range(len(neighbours)))],
    )
    with pytest.raises(MotionError) as refusal:
        PandaPickAndPlace().plan(request)
    assert refusal.value.code == "no_clearance"
    assert refusal.value.entity is not None and refusal.value.entity.startswith("n")
    assert refusal.value.entity in refusal.value.message
    assert refusal.value.stage == "pick"  # no move of this cube can be made, wherever it goes
    # The same ring around the goal instead: the cube can be picked, not put there.
    walled_goal = request.model_copy(
        update={
            "pick": request.place,
            "place": request.pick,
            "obstacles": [(0.4, 0.15, stack_z(0)), *neighbours],
        }
    )
    with pytest.raises(MotionError) as at_the_goal:
        PandaPickAndPlace().plan(walled_goal)
    assert (at_the_goal.value.code, at_the_goal.value.stage) == ("no_clearance", "place")
    # Single cubes 6.5 cm away: the hand passes above them, the fingers between them.
    low = _ring((0.5, 0.0), 0.065, 1)
    request = request.model_copy(
        update={
            "obstacles": [(0.5, 0.0, stack_z(0)), *low],
            "obstacle_ids": ["picked", *(f"n{k}" for k in range(4))],
        }
    )
    PandaPickAndPlace().plan(request)


def test_a_set_aside_onto_a_free_table_spot_keeps_clear() -> None:
    """A set-aside is a pick-and-place to a table pose: the goal's neighbours are kept clear too.
    Here tall stacks stand 7 cm on either side of the spot (along x): the hand, 18 cm across its
    fingers' axis, fits only turned to put that axis along y, one of the four release yaws."""
    planner = PandaPickAndPlace(table_z=TABLE_Z, cube_size=CUBE)
    spot = (0.42, 0.1)
    sides = [(spot[0] + dx, spot[1], stack_z(level)) for dx in (-0.07, 0.07) for level in range(3)]
    obstacles = [(0.55, -0.1, stack_z(0)), (0.55, -0.1, stack_z(1)), *sides]
    request = MotionRequest(
        pick={"position": (0.55, -0.1, stack_z(1))},
        place={"position": (*spot, stack_z(0)), "orientation": yaw_quaternion(0.4)},
        joint_positions=READY.tolist(),
        gripper_width=0.08,
        obstacles=obstacles,
        obstacle_orientations=[(1.0, 0.0, 0.0, 0.0)] * len(obstacles),
        obstacle_ids=[f"c{k}" for k in range(len(obstacles))],
    )
    samples = planner.plan_samples(request)
    assert independent_clearance(samples, request, planner) >= 0.0
    release = tcp_during(samples, "open")[0]
    # The fingers close along the TCP's y axis, at the cube's yaw (0.4 rad): nearer world y than x.
    assert abs(release[1, 1]) == pytest.approx(math.cos(0.4), abs=1e-3)


def test_the_cell_description_sets_the_cube_and_the_table() -> None:
    from pickgraph.proto.cell import CellDescription

    planner = PandaPickAndPlace(cell=CellDescription(cube_edge_m=0.025, table_z_m=0.1))
    assert (planner.cube_size, planner.table_z) == (0.025, 0.1)
    request = MotionRequest(
        pick={"position": (0.5, 0.0, 0.1125)},
        place={"position": (0.4, 0.1, 0.1125)},
        joint_positions=READY.tolist(),
        gripper_width=0.08,
    )
    samples = planner.plan_samples(request)
    assert [c.width for c in samples.gripper if c.force is not None] == [0.025]
    # The fingertips grasp above the cube's centre just enough to miss the table by SUPPORT_GAP.
    grasp = tcp_during(samples, "close")[0, :3, 3]
    assert grasp[2] == pytest.approx(0.1125 + planner.grasp_lift, abs=1e-4) and planner.grasp_lift < 0.005


def test_the_default_cells_tallest_stack_is_the_one_the_arm_reaches() -> None:
    """``CellDescription.max_stack_m``: the Panda picks from a stack that tall at the workspace's
    far corner and carries the cube to the near one; one cube taller is refused."""
    from pickgraph.proto.cell import CellDescription

    cell = CellDescription.default()
    planner = PandaPickAndPlace(cell=cell)
    corner = (cell.workspace_x_m[1], cell.workspace_y_m[1])

    def from_stack(height: int) -> MotionRequest:
        column = [(*corner, cell.table_z_m + cell.cube_edge_m * (k + 0.5)) for k in range(height)]
        return MotionRequest(
            pick={"position": column[-1]},
            place={"position": (cell.workspace_x_m[0], cell.workspace_y_m[0], column[0][2])},
            joint_positions=READY.tolist(),
            gripper_width=0.08,
            obstacles=column,
        )

    planner.plan(from_stack(cell.max_stack_cubes))
    with pytest.raises(MotionError) as refusal:
        planner.plan(from_stack(cell.max_stack_cubes + 1))
    assert refusal.value.code == "unreachable"


def _between_two(distance: float, rng: np.random.Generator) -> MotionRequest:
    """Pick a cube on the table with two cubes ``distance`` to ``distance`` + 5 mm from it (and
    from each other) at random directions and yaws; put it down far from both."""
    centre = np.array([rng.uniform(0.4, 0.65), rng.uniform(-0.15, 0.15)])
    neighbours: list[np.ndarray] = []
    while len(neighbours) < 2:
        angle, radius = rng.uniform(0.0, 2 * math.pi), rng.uniform(distance, distance + 0.005)
        spot = centre + radius * np.array([math.cos(angle), math.sin(angle)])
        if all(np.linalg.norm(spot - other) >= distance for other in neighbours):
            neighbours.append(spot)
    z = TABLE_Z + CUBE / 2
    return MotionRequest(
        pick={"position": (*centre, z), "orientation": yaw_quaternion(rng.uniform(0.0, math.pi / 2))},
        place={"position": (0.5, 0.25 if centre[1] < 0 else -0.25, z)},
        joint_positions=READY.tolist(),
        gripper_width=0.08,
        obstacles=[(*spot, z) for spot in neighbours],
        obstacle_orientations=[yaw_quaternion(rng.uniform(0.0, math.pi / 2)) for _ in neighbours],
    )


def test_stack_room_is_what_the_fingers_need_between_two_neighbours() -> None:
    """``stack_room_m`` (6.7 cm with 2 cm cubes), the spacing the demo draws stacks at: a cube
    between two neighbours that far away is picked at any yaws; at 5 cm some picks are refused."""
    planner = PandaPickAndPlace(table_z=TABLE_Z, cube_size=CUBE)
    assert planner.stack_room_m == pytest.approx(0.0666, abs=5e-4)
    assert PandaPickAndPlace(cube_size=0.025).stack_room_m > planner.stack_room_m
    rng = np.random.default_rng(0)
    for _ in range(20):
        planner.plan(_between_two(planner.stack_room_m, rng))
    refused = 0
    for _ in range(20):
        try:
            planner.plan(_between_two(0.05, rng))
        except MotionError as refusal:
            assert refusal.code == "no_clearance"
            refused += 1
    assert refused > 0


def test_reach_is_what_plan_can_pick() -> None:
    """``can_reach`` (the ``ReachCheck`` capability): the workspace's corners and a cube beside it
    are reachable and planned; a cube past the arm's reach, one on an edge and one below the table
    are not, with ``plan``'s own codes, and ``plan`` refuses them too."""
    from pickgraph.proto.cell import CellDescription
    from pickgraph.proto.plugins import MotionPlugin, ReachCheck

    cell = CellDescription.default()
    planner = PandaPickAndPlace(cell=cell)
    assert isinstance(planner, ReachCheck) and isinstance(planner, MotionPlugin)
    z = stack_z(0)
    on_edge = (0.9239, 0.3827, 0.0, 0.0)  # 45° about x

    def plan(
        position: tuple[float, float, float], orientation: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0)
    ) -> None:
        planner.plan(
            MotionRequest(
                pick={"position": position, "orientation": orientation},
                place={"position": (0.5, 0.0, z)},
                joint_positions=READY.tolist(),
                gripper_width=0.08,
            )
        )

    corners = [(x, y, z) for x in cell.workspace_x_m for y in cell.workspace_y_m]
    for position in [*corners, (0.5, -0.3, z), (0.7, 0.0, stack_z(8))]:
        assert planner.can_reach(position).ok, position
        plan(position)
    refused = [
        ((0.98, 0.0, z), (1.0, 0.0, 0.0, 0.0), "unreachable"),
        ((0.5, 0.0, z), on_edge, "invalid_request"),
    ]
    refused.append(((0.5, 0.0, TABLE_Z - 0.1), (1.0, 0.0, 0.0, 0.0), "invalid_request"))
    for position, orientation, code in refused:
        reach = planner.can_reach(position, orientation)
        assert not reach.ok and reach.code == code and reach.reason, position
        with pytest.raises(MotionError) as refusal:
            plan(position, orientation)
        assert refusal.value.code == code


def test_a_cube_dropped_beside_a_stack_does_not_pin_its_top() -> None:
    """A cube dropped on the table 3.4 cm from a two-cube stack (demo --seed 1 --fault drop): its
    pick is refused, naming the stack's top in the hand's way; the top is lifted straight up away
    from the dropped cube (wholly below its bottom), so it can be set aside first, clear by the
    independent check."""
    from pickgraph.proto.cell import CellDescription

    planner = PandaPickAndPlace(cell=CellDescription.default())
    z = stack_z(0)
    cubes = {
        "under": ((0.679, 0.006, z), yaw_quaternion(-1.77)),
        "top": ((0.679, 0.006, z + CUBE), yaw_quaternion(1.2)),
        "dropped": ((0.663, -0.024, z), yaw_quaternion(0.57)),
    }

    def request(pick: str) -> MotionRequest:
        return MotionRequest(
            pick={"position": cubes[pick][0], "orientation": cubes[pick][1]},
            place={"position": (0.45, -0.15, z)},
            joint_positions=READY.tolist(),
            gripper_width=0.08,
            obstacles=[position for position, _ in cubes.values()],
            obstacle_orientations=[orientation for _, orientation in cubes.values()],
            obstacle_ids=list(cubes),
        )

    with pytest.raises(MotionError) as refusal:
        planner.plan(request("dropped"))
    assert refusal.value.code == "no_clearance" and refusal.value.entity == "top"
    assert settled_clearance(request("top"), planner) >= 0.0


# --- TOPP-RA timing ---------------------------------------------------------------------------------


def test_toppra_motions_are_close_to_their_time_optimal_bound() -> None:
    """Each TOPP-RA motion of a plan takes at most 12% longer than the time-optimal bound of its own
    joint path under the velocity and acceleration limits alone (what the jerk bound's two
    averaging windows, the 2% margin and the slow descent's limits applied a window early cost), and
    never less."""
    from pickgraph.plugins.motion.kinematics import LIMITS
    from pickgraph.plugins.motion.timing import TimedPath, time_optimal_bound

    planner = PandaPickAndPlace(table_z=TABLE_Z, cube_size=CUBE)
    rng = np.random.default_rng(11)
    motions = 0
    for _ in range(8):
        samples = planner.plan_samples(random_request(rng).model_copy(update={"obstacles": []}))
        for piece in samples.pieces:
            if isinstance(piece, TimedPath):
                bound = time_optimal_bound(piece.path, LIMITS).duration
                assert bound <= piece.duration <= 1.12 * bound, (piece.name, piece.duration, bound)
                motions += 1
    assert motions >= 24


def test_toppra_is_faster_than_the_double_s_and_passes_through_the_via_points() -> None:
    """The shipped timing takes less robot time than the double-S on the same requests, and it
    does not stop where a straight line meets the next (the top of the descent, of the lift and
    of the descent onto the goal); ``blend=0`` stops there, like the double-S."""
    rng = np.random.default_rng(12)
    requests = [random_request(rng).model_copy(update={"obstacles": []}) for _ in range(6)]
    fast = PandaPickAndPlace(table_z=TABLE_Z, cube_size=CUBE, sample_rate_hz=1000.0)
    stopping = PandaPickAndPlace(table_z=TABLE_Z, cube_size=CUBE, sample_rate_hz=1000.0, blend=0.0)
    slow = PandaPickAndPlace(table_z=TABLE_Z, cube_size=CUBE, sample_rate_hz=1000.0, timing="double_s")
    for request in requests:
        plans = [planner.plan_samples(request) for planner in (fast, stopping, slow)]
        assert plans[0].times[-1] < plans[1].times[-1] < plans[2].times[-1]
        for plan, moving in zip(plans, (True, False, False), strict=True):
            for name in ("descend", "transfer", "descend_place"):
                at = np.argmin(np.abs(plan.times - plan.segment(name).t_start))
                speed = float(np.max(np.abs(plan.velocities[at])))
                assert (speed > 0.05) if moving else (speed < 1e-3), (name, speed)
            assert_within_limits(plan)


def test_the_averaged_time_law_is_consistent_and_bounds_jerk() -> None:
    """``timing``'s averaged law: its velocity, acceleration and jerk are the derivatives of its
    position (finite differences), it starts and ends at rest, and its jerk is within the bound
    the first window promises, ``(max s̈ - min s̈) / τ``, and continuous."""
    from pickgraph.plugins.motion.timing import AveragedLaw, ConstAccelLaw

    rng = np.random.default_rng(13)
    grid = np.linspace(0.0, 1.0, 41)
    velocity = np.concatenate([[0.0], rng.uniform(0.5, 2.0, 39), [0.0]])
    law = AveragedLaw(ConstAccelLaw.of(grid, velocity), tau=0.004, tau2=0.004)
    t = np.linspace(0.0, law.duration, 20001)
    state = law.evaluate(t)
    dt = t[1] - t[0]
    for order in range(3):  # each derivative integrates to the one before it (the jerk is continuous)
        integral = state[0, order] + np.concatenate(
            [[0.0], np.cumsum(0.5 * dt * (state[1:, order + 1] + state[:-1, order + 1]))]
        )
        np.testing.assert_allclose(integral, state[:, order], atol=1e-4 * np.abs(state[:, order]).max())
    np.testing.assert_allclose(state[[0, -1], 0], [0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(state[[0, -1], 1:3], 0.0, atol=1e-9)
    spread = law.law.u.max() - law.law.u.min()
    assert np.max(np.abs(state[:, 3])) <= spread / law.tau + 1e-6


def test_the_gripper_waits_are_the_franka_hands_travel_and_settle() -> None:
    """The waits follow the Franka Hand's model (``gripper.FRANKA_HAND``): the grasp its fingers'
    travel from the opening to the cube at 0.1 m/s and a settle, the release 2 mm a side and a
    settle; a given ``gripper_time`` is a fixed wait for both, as before."""
    from pickgraph.plugins.motion.gripper import FRANKA_HAND

    planner = PandaPickAndPlace()
    travel = (planner.open_width - CUBE) / FRANKA_HAND.width_speed
    assert planner.grasp_time == pytest.approx(travel + FRANKA_HAND.settle)
    assert planner.release_time == pytest.approx(0.004 / FRANKA_HAND.width_speed + FRANKA_HAND.settle)
    assert planner.release_time < planner.grasp_time < 0.3
    fixed = PandaPickAndPlace(gripper_time=0.3)
    assert fixed.grasp_time == fixed.release_time == 0.3
