"""Pictures of the SAPIEN cell through SAPIEN's renderer: the cell description's cameras added to
the scene (``add_cameras``) and their colour and depth read back (``read_picture``, depth from the
camera-frame position)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pickgraph.plugins.sim.sapien_robot import Rig
from pickgraph.proto.cell import HAND_LINK, CameraSpec, CellDescription, pose_matrix
from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.messages import Pose

CV_TO_SAPIEN_CAMERA = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
"""Columns: SAPIEN's camera axes (x forward, y left, z up) in OpenCV's (x right, y down, z forward)."""


def add_cameras(sapien: Any, scene: Any, cell: CellDescription, robot: Any, rig: Rig) -> dict[str, Any]:
    """SAPIEN cameras for the cell description's, by name: pinhole intrinsics as given (SAPIEN
    counts pixel centres half a pixel off OpenCV, hence the +0.5), OpenCV axes turned into SAPIEN's;
    a wrist camera on the hand (``HAND_LINK``) is mounted on ``robot``'s link that holds the TCP."""
    cameras = {}
    for spec in cell.cameras:
        k = spec.intrinsics
        fovy = 2 * math.atan(spec.height / (2 * k.fy))
        rotation = pose_or_identity(spec.mount_pose if spec.is_wrist else spec.pose)
        rotation[:3, :3] = rotation[:3, :3] @ CV_TO_SAPIEN_CAMERA
        if spec.is_wrist:
            on_hand = spec.mount_link == HAND_LINK
            name = rig.tcp_link if on_hand else spec.mount_link
            link = next(link for link in robot.links if link.name == name)
            mount = (rig.hand_in_link if on_hand else np.eye(4)) @ rotation
            camera = scene.add_mounted_camera(
                spec.name, link.entity, sapien.Pose(mount), spec.width, spec.height, fovy, 0.01, 10.0
            )
        else:
            camera = scene.add_camera(spec.name, spec.width, spec.height, fovy, 0.01, 10.0)
            camera.entity.set_pose(sapien.Pose(rotation))
        camera.set_focal_lengths(k.fx, k.fy)
        camera.set_principal_point(k.cx + 0.5, k.cy + 0.5)
        cameras[spec.name] = camera
    return cameras


def read_picture(camera: Any, spec: CameraSpec, link_pose: Pose | None) -> RgbdFrame:
    """The picture ``camera`` (``spec``'s, on a link at ``link_pose`` if a wrist camera) takes of
    the scene as last rendered: sRGB colour, depth in millimetres (0 where nothing is)."""
    camera.take_picture()
    colour = srgb(np.asarray(camera.get_picture("Color"))[..., :3])
    position = np.asarray(camera.get_picture("Position"))
    depth_m = np.maximum(-position[..., 2], 0.0)  # the background's position is 0: no depth
    depth = np.round(depth_m * 1000.0).clip(0, 65535).astype(np.uint16)
    return RgbdFrame(colour=colour, depth=depth, camera=spec.camera_info(link_pose), depth_unit_m=0.001)


def srgb(linear: np.ndarray) -> np.ndarray:
    """Linear 0..1 to sRGB 0..255."""
    linear = np.clip(linear, 0.0, 1.0)
    encoded = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1 / 2.4) - 0.055)
    return np.round(encoded * 255.0).astype(np.uint8)


def pose_or_identity(pose: Pose | None) -> np.ndarray:
    return np.eye(4) if pose is None else pose_matrix(pose)
