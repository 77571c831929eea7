"""A pinhole RGB-D camera over cubes on a table, by ray casting: what a cell without a renderer shows.

Each pixel's ray (OpenCV camera axes: x right, y down, z forward; ``depth`` is the z coordinate in
the camera frame, as RGB-D cameras report it) is intersected with the table plane and with every
cube, a box of edge ``CUBE_EDGE_M`` turned by its yaw. Colours are the types' colours of
``pickgraph.proto.world`` under one directional light; optional noise makes the picture less ideal.
Only cubes resting on a face are drawn (their yaw is kept, any tilt ignored).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.geometry import matrix_to_quaternion, quaternion_to_matrix
from pickgraph.proto.messages import CameraInfo, EntityMsg, Intrinsics, Pose, SceneGraph
from pickgraph.proto.world import CUBE_EDGE_M, TABLE_Z_M, TYPE_COLOURS_RGB

TABLE_RGB = (150, 150, 145)
LIGHT = np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0])
AMBIENT = 0.45


def look_at(position: tuple[float, float, float], target: tuple[float, float, float]) -> Pose:
    """The camera-to-world pose of a camera at ``position`` whose optical axis points at ``target``
    (image x stays horizontal)."""
    forward = np.subtract(target, position)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward], axis=1)  # columns: camera axes in the world
    quaternion = tuple(matrix_to_quaternion(rotation).tolist())
    return Pose(position=position, orientation=quaternion)  # type: ignore[arg-type]


def default_camera(width: int = 640, height: int = 480) -> CameraInfo:
    """In front of the workspace, 0.45 m above the table, looking down at its centre at ~45°."""
    focal = 0.9 * width
    return CameraInfo(
        intrinsics=Intrinsics(fx=focal, fy=focal, cx=width / 2, cy=height / 2),
        pose=look_at((0.5, -0.42, TABLE_Z_M + 0.45), (0.5, 0.0, TABLE_Z_M)),
    )


@dataclass(frozen=True)
class RayCastCamera:
    camera: CameraInfo
    width: int = 640
    height: int = 480
    table_z: float = TABLE_Z_M
    colour_noise: float = 0.0
    """Standard deviation of the colour noise, in 8-bit counts."""
    depth_noise_m: float = 0.0

    def render(self, graph: SceneGraph, rng: np.random.Generator | None = None) -> RgbdFrame:
        """The picture of every entity of ``graph`` (objects and goals alike) as a cube."""
        k, pose = self.camera.intrinsics, self.camera.pose
        rotation = quaternion_to_matrix(pose.orientation)
        origin = np.asarray(pose.position, dtype=float)
        v, u = np.mgrid[0 : self.height, 0 : self.width]
        rays_camera = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones(u.shape)], axis=-1)
        rays = rays_camera.reshape(-1, 3) @ rotation.T  # world directions, camera z component 1
        nearest = np.full(len(rays), np.inf)
        normal = np.zeros((len(rays), 3))
        base = np.zeros((len(rays), 3))
        with np.errstate(divide="ignore", invalid="ignore"):
            t_table = (self.table_z - origin[2]) / rays[:, 2]
        on_table = t_table > 0
        nearest[on_table] = t_table[on_table]
        normal[on_table] = (0.0, 0.0, 1.0)
        base[on_table] = TABLE_RGB
        for entity in graph.entities:
            pixels = self._footprint(np.asarray(entity.position, dtype=float), rotation.T, origin)
            self._cast_cube(entity, pixels, origin, rays, nearest, normal, base)
        shade = AMBIENT + (1.0 - AMBIENT) * np.clip(normal @ LIGHT, 0.0, 1.0)
        colour = base * shade[:, None]
        # Along each ray t is the camera-frame depth, since rays_camera has z = 1.
        depth = nearest.copy()
        rng = rng or np.random.default_rng(0)
        if self.colour_noise:
            colour += rng.normal(0.0, self.colour_noise, colour.shape)
        if self.depth_noise_m:
            depth += rng.normal(0.0, self.depth_noise_m, depth.shape)
        depth_mm = np.where(np.isfinite(depth), np.round(depth * 1000.0), 0).clip(0, 65535)
        return RgbdFrame(
            colour=np.clip(np.round(colour), 0, 255).astype(np.uint8).reshape(self.height, self.width, 3),
            depth=depth_mm.astype(np.uint16).reshape(self.height, self.width),
            camera=self.camera,
            depth_unit_m=0.001,
        )

    def _cast_cube(
        self,
        entity: EntityMsg,
        pixels: np.ndarray,
        origin: np.ndarray,
        rays: np.ndarray,
        nearest: np.ndarray,
        normal: np.ndarray,
        base: np.ndarray,
    ) -> None:
        """Slab test of the rays of ``pixels`` (those near the cube's image) against the cube, in its
        own frame (yaw only)."""
        box = quaternion_to_matrix(entity.orientation)
        yaw = np.arctan2(box[1, 0], box[0, 0])
        to_box = np.array([[np.cos(yaw), np.sin(yaw), 0.0], [-np.sin(yaw), np.cos(yaw), 0.0], [0, 0, 1]])
        o = to_box @ (origin - np.asarray(entity.position))
        d = rays[pixels] @ to_box.T
        half = CUBE_EDGE_M / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-half - o) / d, (half - o) / d
        t_near = np.minimum(t1, t2)
        t_enter = np.nanmax(t_near, axis=1)
        t_exit = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (t_exit >= t_enter) & (t_enter > 0) & (t_enter < nearest[pixels])
        if not hit.any():
            return
        axis = np.argmax(t_near[hit], axis=1)
        local = np.zeros((int(hit.sum()), 3))
        local[np.arange(len(axis)), axis] = -np.sign(d[hit, axis])
        index = pixels[hit]
        nearest[index] = t_enter[hit]
        normal[index] = local @ to_box  # back to the world frame
        base[index] = TYPE_COLOURS_RGB[entity.type % len(TYPE_COLOURS_RGB)]

    def _footprint(self, centre: np.ndarray, to_camera: np.ndarray, origin: np.ndarray) -> np.ndarray:
        """Flat indices of the pixels inside the image of a sphere around the cube (all if behind)."""
        k = self.camera.intrinsics
        x, y, z = to_camera @ (centre - origin)
        radius = CUBE_EDGE_M  # > half the cube's diagonal
        if z <= radius:
            return np.arange(self.width * self.height)
        reach_u, reach_v = k.fx * radius / (z - radius), k.fy * radius / (z - radius)
        u, v = k.cx + k.fx * x / z, k.cy + k.fy * y / z
        u0, u1 = int(max(u - reach_u - 1, 0)), int(min(u + reach_u + 2, self.width))
        v0, v1 = int(max(v - reach_v - 1, 0)), int(min(v + reach_v + 2, self.height))
        if u0 >= u1 or v0 >= v1:
            return np.zeros(0, dtype=np.int64)
        rows, cols = np.mgrid[v0:v1, u0:u1]
        return (rows * self.width + cols).reshape(-1)
