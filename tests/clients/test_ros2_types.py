"""pickgraph.clients.ros2 without zenoh: RIHS01 hashes against ROS's own, CDR round trips, and
rmw_zenoh's keys, tokens, QoS strings, attachments and GIDs against published examples."""

from __future__ import annotations

import numpy as np
import pytest

from pickgraph.clients.ros2 import convert, images, rmw
from pickgraph.clients.ros2.interfaces import (
    NO_TYPE_HASH,
    InterfaceError,
    Interfaces,
    dds_type_name,
    interfaces,
)
from pickgraph.proto import messages as m
from tests.helpers import DOWNWARD_CAMERA, render_markers, sample_trajectory

# RIHS01 hashes published by ROS's own tools (rosidl_generator_type_description), each with where.
DESIGN_DOC = "ros2/rmw_zenoh docs/design.md (commit 2feea92b), key expression examples"
MOVEIT_C = (
    "rosidl_generator_c output committed in orka375/moveit2 (commit 5d41409f), "
    "install/moveit_msgs/.../msg/detail/robot_trajectory__description.c, its EXPECTED_HASH table"
)
HPM = "rosidl_generator_c output (ROS 2 Kilted, micro-ROS) committed in hpmicro/hpm_sdk (commit a52d08d1), "
HPM_INCLUDE = "middleware/microros/kilted/include/"
XBLICK = (
    "liveliness tokens captured from rmw_zenoh_cpp 0.2.13 on ROS 2 Jazzy, in xblick/xblick tests/test_ros.py"
)
PUBLISHED_HASHES = {
    "std_msgs/msg/String": ("df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18", DESIGN_DOC),
    "example_interfaces/srv/AddTwoInts": (
        "e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a",
        DESIGN_DOC,
    ),
    "trajectory_msgs/msg/JointTrajectory": (
        "179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e",
        MOVEIT_C,
    ),
    "std_msgs/msg/Header": ("f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01", MOVEIT_C),
    "builtin_interfaces/msg/Time": (
        "b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197",
        MOVEIT_C,
    ),
    "builtin_interfaces/msg/Duration": (
        "e8d009f659816f758b75334ee1a9ca5b5c0b859843261f14c7f937349599d93b",
        MOVEIT_C,
    ),
    "geometry_msgs/msg/Twist": ("9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a", MOVEIT_C),
    "sensor_msgs/msg/CameraInfo": (
        "b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275",
        HPM + HPM_INCLUDE + "sensor_msgs/sensor_msgs/msg/detail/camera_info__description.c",
    ),
    "sensor_msgs/msg/JointState": (
        "a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
        HPM + HPM_INCLUDE + "sensor_msgs/sensor_msgs/msg/detail/joint_state__description.c",
    ),
    "visualization_msgs/msg/MarkerArray": (
        "86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf",
        HPM + HPM_INCLUDE + "visualization_msgs/visualization_msgs/msg/detail/marker_array__description.c",
    ),
    "visualization_msgs/msg/Marker": (
        "45b13ccf791f225962bf74e746f9644518855d783a6f42ba0cc14fde2b4f3ce0",
        HPM + HPM_INCLUDE + "visualization_msgs/.../marker_array__description.c, EXPECTED_HASH",
    ),
    "geometry_msgs/msg/Pose": (
        "d501954e9476cea2996984e812054b68026ae0bfae789d9a10b23daf35cc90fa",
        HPM + HPM_INCLUDE + "visualization_msgs/.../marker_array__description.c, EXPECTED_HASH",
    ),
    "std_srvs/srv/Trigger": (
        "eeff2cd6fa5ad9d27cdf4dec64818317839b62f212a91e6b5304b634b2062c5f",
        HPM + HPM_INCLUDE + "std_srvs/std_srvs/srv/detail/trigger__description.c",
    ),
    "std_srvs/srv/Trigger_Request": (
        "d010825374ce8918e72bfd826c82603e60f45419e932ea976f807b74a863a199",
        HPM + HPM_INCLUDE + "std_srvs/std_srvs/srv/detail/trigger__description.c",
    ),
    "std_srvs/srv/Trigger_Event": (
        "ec4a1d26b0575e61906890342aba9523a2360e9845857c5590fa6e23bc39e1c2",
        HPM + HPM_INCLUDE + "std_srvs/std_srvs/srv/detail/trigger__description.c",
    ),
    "service_msgs/msg/ServiceEventInfo": (
        "41bcbbe07a75c9b52bc96bfd5c24d7f0fc0a08c0cb7921b3373c5732345a6f45",
        HPM + HPM_INCLUDE + "std_srvs/std_srvs/srv/detail/trigger__description.c, EXPECTED_HASH",
    ),
    "sensor_msgs/msg/Image": ("d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47", XBLICK),
    "tf2_msgs/msg/TFMessage": ("e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087", XBLICK),
    "rcl_interfaces/srv/GetParameters": (
        "bf9803d5c74cf989a5de3e0c2e99444599a627c7ff75f97b8c05b01003675cbc",
        XBLICK,
    ),
}

# rmw_zenoh_cpp 0.2.13 (ROS 2 Jazzy) on domain 87, captured and published in xblick/xblick
# tests/test_ros.py: demo_nodes_cpp's talker node, its chatter publisher, and the attachment and
# CDR payload of its sample "Hello World: 3".
TALKER_NODE = "@ros2_lv/87/78cf7f7f723020cd89f943acf3eb2710/0/0/NN/%/%/talker"
TALKER_CHATTER = (
    "@ros2_lv/87/78cf7f7f723020cd89f943acf3eb2710/0/11/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
    "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,"
)
TALKER_GET_PARAMETERS = (
    "@ros2_lv/87/78cf7f7f723020cd89f943acf3eb2710/0/2/SS/%/%/talker/%talker%get_parameters/rcl_interfaces::"
    "srv::dds_::GetParameters_/RIHS01_bf9803d5c74cf989a5de3e0c2e99444599a627c7ff75f97b8c05b01003675cbc/::,"
    "1000:,:,:,,"
)
CHATTER_ATTACHMENT = bytes.fromhex("0300000000000000dca5f02d39ace8181031b1bb10e2fda68e3b7018e216540748")
CHATTER_PAYLOAD = bytes.fromhex("000100000f00000048656c6c6f20576f726c643a203300")
# The same file: an rmw_zenoh_cpp 0.10.6 (Lyrical) publisher and the GID in its samples' attachment.
LYRICAL_CAM2IMAGE = (
    "@ros2_lv/77/1b98790c445491809533e78cc3304fd5/0/10/MP/%/%/cam2image/%lyrg%image_raw/sensor_msgs::"
    "msg::dds_::Image_/RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47/"
    "::2,10:,:,:,,/backends:cpu:"
)
LYRICAL_CAM2IMAGE_GID = "3d71c655915d7801d6885bcb18590281"
STRING_HASH = "RIHS01_" + PUBLISHED_HASHES["std_msgs/msg/String"][0]
ADD_TWO_INTS_HASH = "RIHS01_" + PUBLISHED_HASHES["example_interfaces/srv/AddTwoInts"][0]


@pytest.fixture(scope="module")
def types() -> Interfaces:
    types = Interfaces()
    # Not served here; defined for the published vectors (their .srv text as the packages ship it).
    types.add_service("example_interfaces/srv/AddTwoInts", "int64 a\nint64 b\n---\nint64 sum\n")
    types.add_service("rcl_interfaces/srv/GetParameters", "string[] names\n---\nParameterValue[] values\n")
    return types


@pytest.mark.parametrize("typename", sorted(PUBLISHED_HASHES))
def test_type_hash_is_the_published_one(types, typename):
    expected, _where = PUBLISHED_HASHES[typename]
    assert types.type_hash(typename) == f"RIHS01_{expected}"


def test_rosbags_hash_differs_only_where_a_char_field_is(types):
    """rosbags' own RIHS01 gives a msg char IDL char's type id: wrong for ServiceEventInfo (its
    client_gid is char[16]); right for the types without char fields."""
    store = types.store
    info = "service_msgs/msg/ServiceEventInfo"
    assert store.hash_rihs01(info) != types.type_hash(info) == "RIHS01_" + PUBLISHED_HASHES[info][0]
    for typename in (
        "sensor_msgs/msg/Image",
        "visualization_msgs/msg/MarkerArray",
        "pickgraph_msgs/msg/Decision",
    ):
        assert store.hash_rihs01(typename) == types.type_hash(typename)


def test_pickgraph_msgs_come_from_the_interface_package(types):
    fields = dict(types.store.fielddefs["pickgraph_msgs/msg/Entity"][1])
    assert set(fields) == {"id", "kind", "type", "pose", "inferred"}
    assert types.message_class("pickgraph_msgs/msg/Decision").STATUS_OK == "ok"
    assert types.message_class("pickgraph_msgs/srv/Decide_Request").GUARD_OFF == 2
    assert types.services["pickgraph_msgs/srv/Decide"].response == "pickgraph_msgs/srv/Decide_Response"
    assert types.type_hash("pickgraph_msgs/srv/Decide").startswith("RIHS01_")
    assert interfaces("humble").type_hash("sensor_msgs/msg/Image") == NO_TYPE_HASH
    with pytest.raises(InterfaceError):
        Interfaces("rolling")
    with pytest.raises(InterfaceError):
        types.type_hash("pickgraph_msgs/msg/Nothing")


def test_cdr_of_the_talker_sample_and_round_trips(types):
    message = types.deserialize(CHATTER_PAYLOAD, "std_msgs/msg/String")
    assert message.data == "Hello World: 3"
    assert types.serialize(message) == CHATTER_PAYLOAD
    request = convert.ros_decide_request(types, _one_shot_request())
    again = types.deserialize(types.serialize(request), "pickgraph_msgs/srv/Decide_Request")
    assert convert.decide_request_of(again) == _one_shot_request()
    reply = _reply()
    decision = types.deserialize(
        types.serialize(convert.ros_decision(types, reply, 12.5)), "pickgraph_msgs/msg/Decision"
    )
    assert convert.ros_decision_key(decision) == convert.decision_key(reply)
    assert convert.seconds_of(decision.header.stamp) == 12.5
    assert [(s.id, s.score) for s in decision.object_scores] == list(reply.object_scores.items())
    for typename, message in (
        ("visualization_msgs/msg/MarkerArray", convert.ros_markers(types, _scene(), 1.0)),
        ("tf2_msgs/msg/TFMessage", convert.ros_transforms(types, _scene(), 1.0)),
        ("trajectory_msgs/msg/JointTrajectory", convert.ros_trajectory(types, sample_trajectory(), 1.0)),
        ("sensor_msgs/msg/JointState", convert.ros_joint_state(types, ["a", "b"], [0.1, 0.2], [0.0, 1.0])),
    ):
        data = types.serialize(message, typename)
        assert types.serialize(types.deserialize(data, typename), typename) == data


def test_markers_are_cubes_coloured_by_type(types):
    markers = convert.ros_markers(types, _scene(), 2.0).markers
    marker = types.message_class("visualization_msgs/msg/Marker")
    assert markers[0].action == marker.DELETEALL
    cubes = markers[1:]
    assert [c.type for c in cubes] == [marker.CUBE] * 3
    assert [c.ns for c in cubes] == ["goals", "objects", "objects"]
    assert cubes[0].color.a < 1.0 == cubes[1].color.a
    assert (cubes[1].color.r, cubes[1].color.g) != (cubes[2].color.r, cubes[2].color.g)  # types 0 and 1
    assert cubes[1].scale.x == pytest.approx(0.02)


def test_image_encodings_and_row_padding(types):
    frame = render_markers(_scene())
    colour, depth, info = images.ros_frame(types, frame, 3.0, "camera_optical_frame")
    back = images.frame_of(colour, depth, info, DOWNWARD_CAMERA.pose)
    assert np.array_equal(back.colour, frame.colour)
    assert np.allclose(back.depth_m()[frame.depth > 0], frame.depth_m()[frame.depth > 0], atol=5e-4)
    assert back.camera == DOWNWARD_CAMERA
    # bgr8 with padded rows, and big-endian 16UC1
    bgr = images.ros_image(types, frame.colour[:, :, ::-1], "bgr8", 3.0, "c")
    padded = np.zeros((frame.height, frame.width * 3 + 4), np.uint8)
    padded[:, : frame.width * 3] = frame.colour[:, :, ::-1].reshape(frame.height, -1)
    bgr.step, bgr.data = frame.width * 3 + 4, padded.reshape(-1)
    assert np.array_equal(images.colour_of(bgr), frame.colour)
    millimetres = (np.arange(12, dtype=np.uint16) * 100).reshape(3, 4)
    big = images.ros_image(types, millimetres.astype(">u2"), "16UC1", 0.0, "c")
    big.is_bigendian = 1
    assert np.array_equal(images.depth_of(big)[0], millimetres)
    metres = images.ros_image(types, np.full((3, 4), np.nan, np.float32), "32FC1", 0.0, "c")
    depth, unit = images.depth_of(metres)  # REP 118: NaN is no reading, pickgraph's 0
    assert unit == 1.0 and depth.dtype == np.float32 and not depth.any()
    with pytest.raises(convert.ConversionError, match="rgb8 or bgr8"):
        images.colour_of(images.ros_image(types, millimetres, "mono16", 0.0, "c"))
    short = images.ros_image(types, frame.colour, "rgb8", 0.0, "c")
    short.data = short.data[:-1]
    with pytest.raises(convert.ConversionError, match="bytes"):
        images.colour_of(short)


def test_keys_and_tokens_of_the_design_document():
    assert dds_type_name("std_msgs/msg/String") == "std_msgs::msg::dds_::String_"
    assert rmw.data_key(0, "/chatter", "std_msgs/msg/String", STRING_HASH) == (
        "0/chatter/std_msgs::msg::dds_::String_/" + STRING_HASH
    )
    assert rmw.data_key(0, "/robot1/chatter", "std_msgs/msg/String", STRING_HASH) == (
        "0/robot1/chatter/std_msgs::msg::dds_::String_/" + STRING_HASH
    )
    assert rmw.data_key(2, "/add_two_ints", "example_interfaces/srv/AddTwoInts", ADD_TWO_INTS_HASH) == (
        "2/add_two_ints/example_interfaces::srv::dds_::AddTwoInts_/" + ADD_TWO_INTS_HASH
    )
    zid = "aac3178e146ba6f1fc6e6a4085e77f21"
    assert rmw.node_token(2, zid, 0, "/", "listener") == f"@ros2_lv/2/{zid}/0/0/NN/%/%/listener"
    listener = rmw.entity_token(
        2,
        zid,
        0,
        10,
        rmw.SUBSCRIPTION,
        "/",
        "listener",
        "/chatter",
        "std_msgs/msg/String",
        STRING_HASH,
        rmw.DEFAULT_QOS,
    )
    assert listener == (
        f"@ros2_lv/2/{zid}/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/{STRING_HASH}/::,10:,:,:,,"
    )
    talker_zid = "8b20917502ee955ac4476e0266340d5c"
    talker = rmw.entity_token(
        2,
        talker_zid,
        0,
        10,
        rmw.PUBLISHER,
        "/",
        "talker",
        "/chatter",
        "std_msgs/msg/String",
        STRING_HASH,
        rmw.Qos(depth=7),
    )
    assert talker == (
        f"@ros2_lv/2/{talker_zid}/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,"
    )
    server_zid = "f9980ee0495eaafb3e38f0d19e2eae12"
    server = rmw.entity_token(
        2,
        server_zid,
        0,
        10,
        rmw.SERVICE,
        "/",
        "add_two_ints_server",
        "/add_two_ints",
        "example_interfaces/srv/AddTwoInts",
        ADD_TWO_INTS_HASH,
        rmw.SERVICE_QOS,
    )
    assert server == (
        f"@ros2_lv/2/{server_zid}/0/10/SS/%/%/add_two_ints_server/%add_two_ints/"
        f"example_interfaces::srv::dds_::AddTwoInts_/{ADD_TWO_INTS_HASH}/::,10:,:,:,,"
    )


def test_tokens_captured_from_jazzy_parse_and_rebuild(types):
    token = rmw.parse_token(TALKER_GET_PARAMETERS)
    assert (token.kind, token.namespace, token.node, token.name) == (
        "SS",
        "/",
        "talker",
        "/talker/get_parameters",
    )
    assert token.typename == "rcl_interfaces/srv/GetParameters"
    assert token.type_hash == types.type_hash("rcl_interfaces/srv/GetParameters")
    rebuilt = rmw.entity_token(
        87,
        token.zid,
        0,
        2,
        rmw.SERVICE,
        "/",
        "talker",
        rmw.fully_qualified("~/get_parameters", "/", "talker"),
        "rcl_interfaces/srv/GetParameters",
        token.type_hash,
        rmw.Qos(depth=1000),
    )
    assert rebuilt == TALKER_GET_PARAMETERS
    assert rmw.parse_token(TALKER_NODE).kind == rmw.NODE
    assert rmw.parse_token(LYRICAL_CAM2IMAGE).typename == "sensor_msgs/msg/Image"
    for bad in ("@ros2_lv/87/x", TALKER_CHATTER.replace("/MP/", "/XX/"), "0/chatter/x/y"):
        with pytest.raises(rmw.RmwError):
            rmw.parse_token(bad)


def test_qos_strings():
    assert rmw.Qos().key() == "::,:,:,:,,"
    assert rmw.SENSOR_QOS.key() == "2::,5:,:,:,,"
    assert rmw.Qos(durability=rmw.TRANSIENT_LOCAL, depth=1000, lifespan=(10, 0)).key() == ":1:,1000:,:10,0:,,"


def test_attachment_and_gid_of_the_talker_sample():
    attachment = rmw.Attachment.decode(CHATTER_ATTACHMENT)
    assert attachment.sequence_number == 3 and attachment.source_timestamp_ns > 1_700_000_000 * 10**9
    assert attachment.encode() == CHATTER_ATTACHMENT
    assert rmw.gid_of(TALKER_CHATTER) == attachment.source_gid  # XXH3-128 of the publisher's token
    assert rmw.gid_of(LYRICAL_CAM2IMAGE).hex() == LYRICAL_CAM2IMAGE_GID
    for bad in (b"", CHATTER_ATTACHMENT[:-1], CHATTER_ATTACHMENT[:16] + b"\x0f" + CHATTER_ATTACHMENT[17:]):
        with pytest.raises(rmw.RmwError):
            rmw.Attachment.decode(bad)


def test_attachment_is_zenoh_exts_serialisation():
    """rmw_zenoh writes the attachment with zenoh-ext's serializer: int64, int64, 16 bytes."""
    from zenoh.ext import Int64, z_serialize

    gid = bytes(range(16))
    expected = z_serialize((Int64(7), Int64(1_760_000_000_123_456_789), gid)).to_bytes()
    assert rmw.Attachment(7, 1_760_000_000_123_456_789, gid).encode() == expected


def test_names():
    assert rmw.fully_qualified("~/decide", "/", "pickgraph_bridge") == "/pickgraph_bridge/decide"
    assert rmw.fully_qualified("~/decide", "/cell1", "bridge") == "/cell1/bridge/decide"
    assert rmw.fully_qualified("scene", "/cell1") == "/cell1/scene"
    assert rmw.fully_qualified("/camera/camera/color/image_raw") == "/camera/camera/color/image_raw"
    assert rmw.mangle("/camera/camera/color/image_raw") == "%camera%camera%color%image_raw"
    for bad in ("", "a//b", "a/", "a b"):
        with pytest.raises(rmw.RmwError):
            rmw.fully_qualified(bad)


# --- helpers ---------------------------------------------------------------------------------------


def _scene() -> m.SceneGraph:
    return m.SceneGraph(
        entities=[
            m.EntityMsg(id="g0", kind="goal", type=0, position=(0.5, 0.1, 0.21)),
            m.EntityMsg(id="o0", kind="object", type=0, position=(0.4, -0.1, 0.21)),
            m.EntityMsg(
                id="o1",
                kind="object",
                type=1,
                position=(0.6, -0.1, 0.21),
                orientation=(0.92388, 0, 0, 0.38268),
            ),
        ]
    )


def _one_shot_request() -> m.DecideRequest:
    goal = m.SceneGraph(entities=[m.EntityMsg(id="g0", kind="object", type=0, position=(0.5, 0.1, 0.21))])
    current = m.SceneGraph(entities=[m.EntityMsg(id="o0", kind="object", type=0, position=(0.4, -0.1, 0.21))])
    return m.DecideRequest(
        goal=goal,
        current=current,
        options=m.DecideOptions(
            guard=False,
            set_aside=False,
            avoid=[m.AvoidMove(object="o0", goal=None, target=(0.4, 0.0, 0.21), reason="no clearance")],
            build_order="low_first",
            clear_for=["o0"],
        ),
        request_id="r-1",
    )


def _reply() -> m.DecideReply:
    return m.DecideReply(
        status="ok",
        action="place",
        object=m.ChosenEntity(id="o0", type=0, position=(0.4, -0.1, 0.21), orientation=(1, 0, 0, 0)),
        goal=m.ChosenEntity(id="goal/g0", type=0, position=(0.5, 0.1, 0.21), orientation=(1, 0, 0, 0)),
        target=m.TargetPose(position=(0.5, 0.1, 0.21), orientation=(1, 0, 0, 0)),
        outlook=m.Outlook(completable=True, direct=True, set_asides=0, lower_bound=0, exact=True),
        object_scores={"o0": 0.9},
        goal_scores={"goal/g0": 0.8},
        model_id="pg-test",
        instance="test",
    )
