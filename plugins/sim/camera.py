"""A pinhole RGB-D camera over cubes on a table, by ray casting: what a cell without a renderer shows.

Each pixel's ray (OpenCV camera axes: x right, y down, z forward; ``depth`` is the z coordinate in
the camera frame, as RGB-D cameras report it) is intersected with the table plane and with every
cube, a box of the cell's cube edge turned by its yaw. Colours are the cell's palette and table
colour (``pickgraph.proto.cell``) under one directional light; optional noise makes the picture
less ideal, and ``under_light`` recolours a picture as a warmer or colder, dimmer or brighter light
would. Only cubes resting on a face are drawn (their yaw is kept, any tilt ignored).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pickgraph.proto.cell import CellDescription, default_fixed_camera
from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.geometry import quaternion_to_matrix
from pickgraph.proto.messages import CameraInfo, EntityMsg, Pose, SceneGraph

LIGHT = np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0])
AMBIENT = 0.45


def default_camera(width: int = 640, height: int = 480) -> CameraInfo:
    """The default cell's fixed camera (``pickgraph.proto.cell.default_fixed_camera``)."""
    return default_fixed_camera(width, height).camera_info()


_XYZ_TO_LINEAR_SRGB = np.array(
    [[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415], [0.0557, -0.2040, 1.0570]]
)


def blackbody_rgb(kelvin: float) -> np.ndarray:
    """The white point of a black body at ``kelvin`` (1667-25000 K) in linear sRGB, scaled so that
    its largest channel is 1 (sRGB's own white, D65, is about 6500 K). The Planckian locus in CIE
    xy is Kim et al.'s cubic fit (2002), accurate to ~1e-3 in x and y."""
    if not 1667.0 <= kelvin <= 25000.0:
        raise ValueError(f"kelvin must be 1667..25000, got {kelvin}")
    t = kelvin
    if t <= 4000.0:
        x = -0.2661239e9 / t**3 - 0.2343589e6 / t**2 + 0.8776956e3 / t + 0.179910
    else:
        x = -3.0258469e9 / t**3 + 2.1070379e6 / t**2 + 0.2226347e3 / t + 0.240390
    if t <= 2222.0:
        y = -1.1063814 * x**3 - 1.34811020 * x**2 + 2.18555832 * x - 0.20219683
    elif t <= 4000.0:
        y = -0.9549476 * x**3 - 1.37418593 * x**2 + 2.09137015 * x - 0.16748867
    else:
        y = 3.0817580 * x**3 - 5.87338670 * x**2 + 3.75112997 * x - 0.37001483
    rgb = _XYZ_TO_LINEAR_SRGB @ np.array([x / y, 1.0, (1.0 - x - y) / y])
    return np.asarray(rgb / rgb.max())


def under_light(frame: RgbdFrame, kelvin: float = 6500.0, brightness: float = 1.0) -> RgbdFrame:
    """The frame as a light of colour temperature ``kelvin`` and relative ``brightness`` would show
    it (the pictures are taken under sRGB's white): each channel of linear light times the black
    body's white point, then encoded again as sRGB (clipped at 255, as a sensor saturates)."""
    encoded = frame.colour.astype(np.float64) / 255.0
    linear = np.where(encoded <= 0.04045, encoded / 12.92, ((encoded + 0.055) / 1.055) ** 2.4)
    linear *= blackbody_rgb(kelvin) * brightness
    linear = np.clip(linear, 0.0, 1.0)
    out = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1 / 2.4) - 0.055)
    colour = np.round(out * 255.0).astype(np.uint8)
    return RgbdFrame(colour=colour, depth=frame.depth, camera=frame.camera, depth_unit_m=frame.depth_unit_m)


@dataclass(frozen=True)
class RayCastCamera:
    """``camera`` (intrinsics and world pose) and picture size; the cube edge, palette, table colour
    and (unless ``table_z``) table height come from ``cell``."""

    camera: CameraInfo
    width: int = 640
    height: int = 480
    table_z: float | None = None
    colour_noise: float = 0.0
    """Standard deviation of the colour noise, in 8-bit counts."""
    depth_noise_m: float = 0.0
    cell: CellDescription = field(default_factory=CellDescription.default)

    @classmethod
    def of(
        cls, cell: CellDescription, name: str, link_pose: Pose | None = None, **noise: float
    ) -> RayCastCamera:
        """The cell's camera ``name`` (a wrist camera needs the world pose of its link)."""
        spec = cell.camera(name)
        return cls(spec.camera_info(link_pose), spec.width, spec.height, cell=cell, **noise)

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
        table_z = self.cell.table_z_m if self.table_z is None else self.table_z
        with np.errstate(divide="ignore", invalid="ignore"):
            t_table = (table_z - origin[2]) / rays[:, 2]
        on_table = t_table > 0
        nearest[on_table] = t_table[on_table]
        normal[on_table] = (0.0, 0.0, 1.0)
        base[on_table] = self.cell.table_rgb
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
        half = self.cell.cube_edge_m / 2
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
        palette = self.cell.colours
        base[index] = palette[entity.type % len(palette)]

    def _footprint(self, centre: np.ndarray, to_camera: np.ndarray, origin: np.ndarray) -> np.ndarray:
        """Flat indices of the pixels inside the image of a sphere around the cube (all if behind)."""
        k = self.camera.intrinsics
        x, y, z = to_camera @ (centre - origin)
        radius = self.cell.cube_edge_m  # > half the cube's diagonal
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
