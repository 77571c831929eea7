"""Bridge a ROS 2 camera and ROS 2 clients to the planner, over rmw_zenoh (no ROS installation needed).

The bridge is a ROS 2 node (default /pickgraph_bridge) on a zenoh session that speaks rmw_zenoh's
conventions: ROS 2 nodes using rmw_zenoh_cpp (Jazzy or later; Humble's rmw_zenoh with --distro
humble) on the same zenoh network see it in `ros2 node list` and talk to it. It subscribes to a
camera's colour image, registered depth image and camera info (a RealSense driver's topics by
default), pairs them by stamp and asks the planner service:

  ~/memorise_goal   std_srvs/srv/Trigger        perceive the latest frame as the goal configuration
  ~/decide_now      std_srvs/srv/Trigger        decide on the latest frame now
  ~/decide          pickgraph_msgs/srv/Decide   decide on the scene graphs of the request
  ~/decision        pickgraph_msgs/msg/Decision every decision (and ~/decision_json, its JSON)
  ~/scene           pickgraph_msgs/msg/SceneGraph and ~/scene_markers (visualization_msgs/MarkerArray)

With --decide-on frame (the default) every new frame after the goal is memorised is decided on.
The camera's world pose is --camera-pose, or that of the service's cell camera --camera-name.
The ROS side's zenoh session is --ros-connect (rmw_zenoh's router, tcp/127.0.0.1:7447 by default);
the planner's is the connection group's (--connect). Both default to port 7447 of this machine, so
with rmw_zenohd running there either serve the planner on another port (serve --listen
tcp/127.0.0.1:7448, and --connect tcp/127.0.0.1:7448 here), or let it join rmw_zenohd as well
(serve --mode client --connect tcp/127.0.0.1:7447). It runs until SIGINT/SIGTERM or --duration.

Exit codes: 0 stopped, 1 the ROS network cannot be joined, 2 a flag to fix (or a zenoh config
zenoh refuses).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from pickgraph.clients.commands.common import add_connection_arguments, client_of
from pickgraph.cmdline.flags import FlagError, connect_endpoint, listen_endpoint, seconds, wait_seconds


def _pose(text: str):  # -> pickgraph.proto.messages.Pose
    """argparse type of --camera-pose: x,y,z,qw,qx,qy,qz (metres; unit quaternion w first)."""
    from pickgraph.proto.messages import Pose

    try:
        values = [float(v) for v in text.replace(" ", ",").split(",") if v]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give x,y,z,qw,qx,qy,qz") from None
    if len(values) != 7:
        raise argparse.ArgumentTypeError(f"{text!r}: give 7 numbers x,y,z,qw,qx,qy,qz, not {len(values)}")
    norm = sum(v * v for v in values[3:]) ** 0.5
    if not 0.99 <= norm <= 1.01:
        raise argparse.ArgumentTypeError(f"{text!r}: the quaternion's length is {norm:.3f}, not 1")
    return Pose(position=tuple(values[:3]), orientation=tuple(v / norm for v in values[3:]))


def _domain(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a ROS domain id") from None
    if not 0 <= value <= 232:
        raise argparse.ArgumentTypeError(f"ROS domain id {value}: give 0 to 232")
    return value


def _milliseconds(text: str) -> float:
    return seconds(text) / 1e3


HELP = "bridge a ROS 2 camera and ROS 2 clients to the planner over rmw_zenoh"
DESCRIPTION = """\
Run a ROS 2 node (default /pickgraph_bridge) that ROS 2 nodes using rmw_zenoh see and talk
to, no ROS installation needed here. It pairs a camera's colour image, registered depth
image and camera info by stamp, and asks the planner: ~/memorise_goal and ~/decide_now
(std_srvs/Trigger), ~/decide (pickgraph_msgs/Decide on scene graphs); it publishes every
~/decision and the ~/scene (with markers). It runs until SIGINT/SIGTERM or --duration.

Main options: --colour-topic, --depth-topic, --info-topic (a RealSense driver's by
default), --camera-pose or --camera-name (the camera's world pose), --decide-on
frame|request, --ros-connect (rmw_zenoh's router) and --connect (the planner's), --distro.
Both sides default to port 7447 of this machine: serve the planner on another port, or
let it join rmw_zenohd with serve --mode client.

Exit status: 0 stopped, 1 the ROS network cannot be joined, 2 a flag to fix.

example:
  pickgraph ros2 --connect tcp/127.0.0.1:7448 --camera-name fixed
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    _add_ros_arguments(parser.add_argument_group("ROS 2 side (rmw_zenoh)"))
    _add_camera_arguments(parser.add_argument_group("camera"))
    _add_deciding_arguments(parser.add_argument_group("deciding"))
    parser.add_argument(
        "--duration", type=seconds, metavar="S", help="stop after S seconds (default: at SIGINT/SIGTERM)"
    )
    parser.add_argument(
        "--record",
        type=Path,
        metavar="FOLDER",
        help="record every frame pair decided on, its scene and its decision as a rosbag2 bag (MCAP) "
        "in this new folder (pickgraph replay FOLDER asks them again)",
    )
    add_connection_arguments(parser)


def _add_ros_arguments(ros: argparse._ArgumentGroup) -> None:
    from pickgraph.clients.ros2.interfaces import DEFAULT_DISTRO, DISTROS
    from pickgraph.clients.ros2.node import ROUTER_ENDPOINT

    ros.add_argument(
        "--domain",
        type=_domain,
        default=None,
        help="ROS_DOMAIN_ID (default: the environment's ROS_DOMAIN_ID, else 0)",
    )
    ros.add_argument(
        "--distro",
        choices=sorted(DISTROS),
        default=DEFAULT_DISTRO,
        help="ROS 2 distribution of the types (default %(default)s)",
    )
    ros.add_argument(
        "--node-name", default="pickgraph_bridge", help="the bridge's node name (default %(default)s)"
    )
    ros.add_argument("--node-namespace", default="/", help="its namespace (default %(default)s)")
    ros.add_argument(
        "--ros-mode", choices=("peer", "client"), help="zenoh mode of the ROS session (default peer)"
    )
    ros.add_argument(
        "--ros-connect",
        action="append",
        type=connect_endpoint,
        metavar="ENDPOINT",
        help=f"zenoh endpoint of the ROS network (default {ROUTER_ENDPOINT}, rmw_zenoh's router); repeatable",
    )
    ros.add_argument(
        "--ros-listen",
        action="append",
        type=listen_endpoint,
        metavar="ENDPOINT",
        help="where the ROS session listens (default tcp/127.0.0.1:0)",
    )
    ros.add_argument(
        "--ros-zenoh-config",
        type=Path,
        metavar="FILE",
        help="zenoh JSON5 config of the ROS session, passed through",
    )


def _add_camera_arguments(camera: argparse._ArgumentGroup) -> None:
    from pickgraph.clients.ros2 import bridge

    camera.add_argument(
        "--colour-topic",
        default=bridge.COLOUR_TOPIC,
        help="sensor_msgs/msg/Image, rgb8 or bgr8 (default %(default)s)",
    )
    camera.add_argument(
        "--depth-topic",
        default=bridge.DEPTH_TOPIC,
        help="sensor_msgs/msg/Image registered to colour, 16UC1 (mm) or 32FC1 (m) (default %(default)s)",
    )
    camera.add_argument(
        "--info-topic",
        default=bridge.INFO_TOPIC,
        help="sensor_msgs/msg/CameraInfo of the colour camera (default %(default)s)",
    )
    where = camera.add_mutually_exclusive_group()
    where.add_argument(
        "--camera-pose",
        type=_pose,
        metavar="X,Y,Z,QW,QX,QY,QZ",
        help="the camera's world pose (camera-to-world, optical axes)",
    )
    where.add_argument(
        "--camera-name",
        default="fixed",
        help="else: the service's cell camera whose intrinsics and pose the frames take "
        "(default %(default)s)",
    )
    camera.add_argument(
        "--max-skew-ms",
        type=_milliseconds,
        default=0.005,
        dest="max_skew_s",
        metavar="MS",
        help="colour and depth stamps this close are one instant (default 5)",
    )


def _add_deciding_arguments(deciding: argparse._ArgumentGroup) -> None:
    deciding.add_argument(
        "--decide-on",
        choices=("frame", "request"),
        default="frame",
        help="frame: every new frame once a goal is memorised; request: only on ~/decide_now "
        "(default %(default)s)",
    )
    deciding.add_argument(
        "--min-period",
        type=wait_seconds,
        default=0.0,
        metavar="S",
        help="decide on frames at most this often (default: as fast as the service answers)",
    )
    guard = deciding.add_mutually_exclusive_group()
    guard.add_argument("--guard", dest="guard", action="store_true", default=None, help="correct rule breaks")
    guard.add_argument("--no-guard", dest="guard", action="store_false", help="the network's raw choice")
    deciding.add_argument(
        "--place-only", action="store_true", help="never a set-aside (deadlock where one is needed)"
    )


def _domain_of(args: argparse.Namespace) -> int:
    if args.domain is not None:
        return args.domain
    text = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return 0
    try:
        return _domain(text)
    except argparse.ArgumentTypeError as exc:
        raise FlagError(f"ROS_DOMAIN_ID: {exc}") from None


def _recorder(path: Path) -> Any:
    from pickgraph.clients.ros2.recording import EpisodeRecorder

    return EpisodeRecorder(path)


def run(args: argparse.Namespace) -> int:
    import zenoh

    from pickgraph.clients.ros2.bridge import Bridge, BridgeSettings
    from pickgraph.clients.ros2.node import RosNode
    from pickgraph.clients.ros2.rmw import RmwError
    from pickgraph.proto.transport import zenoh_reason

    settings = BridgeSettings(
        colour_topic=args.colour_topic,
        depth_topic=args.depth_topic,
        info_topic=args.info_topic,
        camera_pose=args.camera_pose,
        camera_name=args.camera_name,
        max_skew_s=args.max_skew_s,
        decide_on=args.decide_on,
        min_period_s=args.min_period,
        guard=args.guard,
        set_aside=not args.place_only,
    )
    if args.record is not None and args.record.exists():
        raise FlagError(f"--record {args.record}: it exists; a bag is written to a new folder")
    if args.ros_zenoh_config is not None and not args.ros_zenoh_config.is_file():
        raise FlagError(f"--ros-zenoh-config {args.ros_zenoh_config}: no such file")
    try:
        node = RosNode(
            args.node_name,
            namespace=args.node_namespace,
            domain=_domain_of(args),
            distro=args.distro,
            mode=args.ros_mode,
            connect=args.ros_connect,
            listen=args.ros_listen,
            zenoh_config=args.ros_zenoh_config,
        )
    except RmwError as exc:
        raise FlagError(str(exc)) from None
    except zenoh.ZError as exc:
        raise FlagError(f"the ROS side's zenoh config: {zenoh_reason(exc)}") from None

    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    with client_of(args) as client:
        if not client.discover(timeout=min(2.0, args.timeout)):
            print(f"pickgraph ros2: no planner instance answers yet at {client.endpoints()}", file=sys.stderr)
        try:
            node.open()
        except zenoh.ZError as exc:
            print(f"pickgraph ros2: cannot join the ROS network: {zenoh_reason(exc)}", file=sys.stderr)
            return 1
        try:
            with ExitStack() as stack:
                recorder = stack.enter_context(_recorder(args.record)) if args.record else None
                bridge = stack.enter_context(Bridge(node, client, settings, recorder=recorder))
                prefix = node.resolve("~")
                print(
                    f"pickgraph ros2: ready as node {prefix} on domain {node.domain} ({args.distro}); "
                    f"camera {settings.colour_topic}, {settings.depth_topic}, {settings.info_topic}; "
                    f"services {prefix}/memorise_goal, {prefix}/decide_now, {prefix}/decide",
                    flush=True,
                )
                give_up = None if args.duration is None else time.monotonic() + args.duration
                while not stop.wait(0.1):  # a timed wait, so that signal handlers run promptly
                    if give_up is not None and time.monotonic() >= give_up:
                        break
                print(f"pickgraph ros2: stopping after {bridge.decisions} decisions", flush=True)
        finally:
            node.close()
    return 0
