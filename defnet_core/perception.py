"""Depth image -> the observation of DESIGN.md: a top-down height map of the workspace ROI + cloth mask.

No MuJoCo and no ROS here: the same code turns the simulated Kinect's depth (sim_bridge.kinect) and
the real Kinect V2's ``/kinect2/sd/image_depth_rect`` into observations, so the models never see
which one they came from.

Conventions
- Depth is z-depth along the optical axis (what the Kinect V2 and kinect2_bridge report, and what
  MuJoCo's depth render gives), ``uint16`` millimetres or floating-point metres; 0 (and NaN for
  float) means "no reading", as the Kinect reports it.
- Optical frames: z forward, x right, y down (REP 103); pixel (u, v) = (column, row) with the
  centre of pixel (0, 0) at (0, 0) (OpenCV / camera_info convention).
- ``T_base_camera`` maps points of the camera's optical frame into the UR5's ``base_link`` (not
  ``base``, which is rotated pi about z).
- The height map and its pixel <-> table mapping are those of
  :class:`defnet_core.workspace.WorkspaceConfig`; heights are metres above the table plane.
- The cloth mask is ``uint8`` 0/255 (what the ``mono8`` ``/defnet/observation_mask`` topic and
  OpenCV use); :func:`defnet_core.metrics.mask_iou` takes it or a bool mask.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from defnet_core.config import load_config, require
from defnet_core.workspace import WorkspaceConfig


class PerceptionInputError(ValueError):
    """A depth image, intrinsics or transform handed to perception is unusable; the message names it."""


def _finite(*values) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values)


# --- camera models ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of a rectified image (kinect2_bridge's ``*_rect`` images: no distortion)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self):
        for name in ("width", "height"):
            value = getattr(self, name)
            require(isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= 8192,
                    f"{name} must be an int in [1, 8192] px, got {value!r}")
        for name in ("fx", "fy"):
            value = getattr(self, name)
            require(_finite(value) and value > 0, f"{name} must be a finite focal length > 0 px, got {value!r}")
        require(_finite(self.cx) and -0.5 <= self.cx <= self.width - 0.5,
                f"cx must lie inside the image [-0.5, {self.width - 0.5}] px, got {self.cx!r}")
        require(_finite(self.cy) and -0.5 <= self.cy <= self.height - 0.5,
                f"cy must lie inside the image [-0.5, {self.height - 0.5}] px, got {self.cy!r}")

    @classmethod
    def from_camera_info(cls, k, width: int, height: int) -> "CameraIntrinsics":
        """From a sensor_msgs/CameraInfo-like row-major 3x3 ``k`` (9 numbers) and the image size."""
        k = np.asarray(k, dtype=np.float64).reshape(-1)
        if k.shape != (9,):
            raise PerceptionInputError(f"camera_info k must have 9 numbers, got {k.size}")
        if not np.all(np.isfinite(k)):
            raise PerceptionInputError(f"camera_info k must be finite, got {k.tolist()}")
        if k[1] != 0.0 or k[3] != 0.0 or k[6] != 0.0 or k[7] != 0.0 or k[8] != 1.0:
            raise PerceptionInputError(f"camera_info k must be [fx 0 cx; 0 fy cy; 0 0 1], got {k.tolist()}")
        return cls(width=int(width), height=int(height), fx=float(k[0]), fy=float(k[4]), cx=float(k[2]), cy=float(k[5]))

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K (camera_info ``k``)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points_camera) -> np.ndarray:
        """(..., 3) points in the optical frame (z > 0) -> (..., 2) float pixel coordinates (u, v)."""
        p = np.asarray(points_camera, dtype=np.float64)
        return np.stack([self.fx * p[..., 0] / p[..., 2] + self.cx, self.fy * p[..., 1] / p[..., 2] + self.cy], axis=-1)


@dataclass(frozen=True)
class CameraExtrinsics:
    """``T_base_camera``: the 4x4 rigid transform from the optical frame to ``base_link``."""

    T_base_camera: np.ndarray

    def __post_init__(self):
        T = np.asarray(self.T_base_camera, dtype=np.float64)
        require(T.shape == (4, 4), f"T_base_camera must be 4x4, got shape {T.shape}")
        require(bool(np.all(np.isfinite(T))), f"T_base_camera must be finite, got {T.tolist()}")
        require(np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]),
                f"T_base_camera's last row must be [0 0 0 1], got {T[3].tolist()}")
        R = T[:3, :3]
        require(np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0,
                f"T_base_camera's rotation must be orthonormal with det +1, got {R.tolist()}")
        T = T.copy()
        T.setflags(write=False)
        object.__setattr__(self, "T_base_camera", T)

    @classmethod
    def from_position_quaternion(cls, position, quaternion_xyzw) -> "CameraExtrinsics":
        """From the optical frame's position and unit quaternion (x, y, z, w, ROS order) in base_link."""
        position = np.asarray(position, dtype=np.float64)
        q = np.asarray(quaternion_xyzw, dtype=np.float64)
        if position.shape != (3,) or not np.all(np.isfinite(position)):
            raise PerceptionInputError(f"position must be 3 finite numbers, got {position.tolist()}")
        if q.shape != (4,) or not np.all(np.isfinite(q)) or abs(np.linalg.norm(q) - 1.0) > 1e-6:
            raise PerceptionInputError(f"quaternion_xyzw must be 4 finite numbers of norm 1, got {q.tolist()}")
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(q).as_matrix()
        T[:3, 3] = position
        return cls(T)

    @property
    def rotation(self) -> np.ndarray:
        return self.T_base_camera[:3, :3]

    @property
    def position(self) -> np.ndarray:
        return self.T_base_camera[:3, 3]

    @property
    def quaternion_xyzw(self) -> np.ndarray:
        return Rotation.from_matrix(self.rotation).as_quat()

    def camera_to_base(self, points) -> np.ndarray:
        return np.asarray(points, dtype=np.float64) @ self.rotation.T + self.position

    def base_to_camera(self, points) -> np.ndarray:
        return (np.asarray(points, dtype=np.float64) - self.position) @ self.rotation


# --- camera.yaml -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class CameraStreamConfig:
    """One image stream of the Kinect: its optical frame id and intrinsics."""

    frame_id: str
    intrinsics: CameraIntrinsics

    def __post_init__(self):
        require(isinstance(self.frame_id, str) and self.frame_id.strip() != "",
                f"frame_id must be a non-empty string, got {self.frame_id!r}")
        require(isinstance(self.intrinsics, CameraIntrinsics),
                f"intrinsics must be a mapping of width/height/fx/fy/cx/cy, got {self.intrinsics!r}")


@dataclass(frozen=True)
class CameraMountConfig:
    """Pose of the depth (IR) optical frame in base_link."""

    position_in_base: tuple[float, float, float] = (0.45, 0.0, 0.9)
    quaternion_xyzw_in_base: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    def __post_init__(self):
        require(len(self.position_in_base) == 3 and _finite(*self.position_in_base),
                f"position_in_base must be 3 finite numbers (m), got {self.position_in_base!r}")
        q = self.quaternion_xyzw_in_base
        require(len(q) == 4 and _finite(*q) and abs(math.sqrt(sum(c * c for c in q)) - 1.0) <= 1e-6,
                f"quaternion_xyzw_in_base must be 4 finite numbers of norm 1, got {q!r}")

    @property
    def extrinsics(self) -> CameraExtrinsics:
        return CameraExtrinsics.from_position_quaternion(self.position_in_base, self.quaternion_xyzw_in_base)


@dataclass(frozen=True)
class DepthNoiseModel:
    """The depth sensor's errors: what the simulated Kinect adds, and what the cloth mask must ignore."""

    sigma_mm: float = 1.0            # Gaussian noise along the optical axis
    quantisation_mm: float = 1.0     # readings are rounded to multiples of this (>= 1: the image is uint16 mm)
    missing_fraction: float = 0.005  # share of pixels reported as 0 (no reading) at random
    min_range_m: float = 0.5         # the Kinect V2 reports 0 outside its working range
    max_range_m: float = 4.5
    seed: int = 0                    # seeds the simulated noise; same seed -> same frames

    def __post_init__(self):
        require(_finite(self.sigma_mm) and 0.0 <= self.sigma_mm <= 50.0,
                f"sigma_mm must be in [0, 50] mm, got {self.sigma_mm!r}")
        require(_finite(self.quantisation_mm) and 1.0 <= self.quantisation_mm <= 100.0,
                f"quantisation_mm must be in [1, 100] mm, got {self.quantisation_mm!r}")
        require(_finite(self.missing_fraction) and 0.0 <= self.missing_fraction < 1.0,
                f"missing_fraction must be in [0, 1), got {self.missing_fraction!r}")
        require(_finite(self.min_range_m, self.max_range_m) and 0.0 <= self.min_range_m < self.max_range_m <= 65.0,
                f"need 0 <= min_range_m < max_range_m <= 65 m (uint16 mm), "
                f"got {self.min_range_m!r}, {self.max_range_m!r}")
        require(isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed >= 0,
                f"seed must be an int >= 0, got {self.seed!r}")

    # A table pixel reads above the table by more than this only with probability
    # P(N(0,1) > MASK_NOISE_SIGMAS) ~ 2.9e-7 per depth sample (plus at most half a quantisation
    # step of rounding): about 0.02 false cloth pixels per 200x200 map, each map pixel taking 1-2
    # depth samples at 0.9 m (2.46 mm footprint, 2.5 mm pixels). 4 sigmas would give ~1-2.
    MASK_NOISE_SIGMAS = 5.0

    @property
    def noise_floor_m(self) -> float:
        """Height above the table that sensor noise alone practically never exceeds (see above)."""
        return (self.MASK_NOISE_SIGMAS * self.sigma_mm + 0.5 * self.quantisation_mm) / 1000.0


@dataclass(frozen=True)
class HeightMapConfig:
    """How a depth image becomes a height map (see :class:`HeightMapper`)."""

    mask_threshold_m: float | None = None  # cloth = height above this; None -> the noise model's floor
    max_height_m: float = 0.25             # points higher (the gripper, the arm) are not part of the scene
    max_fill_px: int = 2                   # holes this close to a reading are filled; farther ones stay unobserved

    def __post_init__(self):
        require(self.mask_threshold_m is None or (_finite(self.mask_threshold_m) and 0.0 < self.mask_threshold_m < 0.1),
                f"mask_threshold_m must be null or in (0, 0.1) m, got {self.mask_threshold_m!r}")
        require(_finite(self.max_height_m) and 0.0 < self.max_height_m <= 2.0,
                f"max_height_m must be in (0, 2] m, got {self.max_height_m!r}")
        require(isinstance(self.max_fill_px, int) and not isinstance(self.max_fill_px, bool)
                and 0 <= self.max_fill_px <= 10,
                f"max_fill_px must be an int in [0, 10], got {self.max_fill_px!r}")


@dataclass(frozen=True)
class KinectConfig:
    """config/camera.yaml: the Kinect V2's streams, mount, noise and the height-map settings."""

    depth: CameraStreamConfig
    color: CameraStreamConfig
    mount: CameraMountConfig = field(default_factory=CameraMountConfig)
    noise: DepthNoiseModel = field(default_factory=DepthNoiseModel)
    height_map: HeightMapConfig = field(default_factory=HeightMapConfig)

    def __post_init__(self):
        for name, cls in (("depth", CameraStreamConfig), ("color", CameraStreamConfig), ("mount", CameraMountConfig),
                          ("noise", DepthNoiseModel), ("height_map", HeightMapConfig)):
            require(isinstance(getattr(self, name), cls), f"{name} must be a mapping, got {getattr(self, name)!r}")

    @classmethod
    def load(cls, path="camera.yaml") -> "KinectConfig":
        return load_config(cls, path)

    @property
    def mask_threshold_m(self) -> float:
        if self.height_map.mask_threshold_m is not None:
            return self.height_map.mask_threshold_m
        return self.noise.noise_floor_m


# --- depth -> points -------------------------------------------------------------------------------
def depth_to_metres(depth, intrinsics: CameraIntrinsics) -> np.ndarray:
    """A depth image (uint16 mm, or float metres) -> float32 metres with NaN where there is no reading."""
    depth = np.asarray(depth)
    expected = (intrinsics.height, intrinsics.width)
    if depth.shape != expected:
        raise PerceptionInputError(f"depth image must have shape {expected} (height, width), got {depth.shape}")
    if depth.dtype == np.uint16:
        metres = depth.astype(np.float32) / 1000.0
        metres[depth == 0] = np.nan
    elif depth.dtype in (np.float32, np.float64):
        metres = depth.astype(np.float32)
        if np.any(metres < 0):
            raise PerceptionInputError(f"float depth must be >= 0 m, got a minimum of {np.nanmin(metres)!r}")
        if np.any(np.isinf(metres)):
            raise PerceptionInputError("float depth must not contain inf")
        metres[metres == 0] = np.nan
    else:
        raise PerceptionInputError(f"depth dtype must be uint16 (mm) or float32/float64 (m), got {depth.dtype}")
    if np.all(np.isnan(metres)):
        raise PerceptionInputError(f"depth image {expected} has no valid pixel (all 0 / NaN)")
    return metres


def _pixel_rays(intrinsics: CameraIntrinsics) -> np.ndarray:
    """(H*W, 3) optical-frame directions with z = 1 through every pixel centre, row-major."""
    v, u = np.mgrid[0:intrinsics.height, 0:intrinsics.width]
    x = (u.reshape(-1) - intrinsics.cx) / intrinsics.fx
    y = (v.reshape(-1) - intrinsics.cy) / intrinsics.fy
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def depth_to_points(depth, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Back-project a depth image to (N, 3) optical-frame points, one per valid pixel, row-major.

    Pinhole model with z-depth: X = (u - cx) z / fx, Y = (v - cy) z / fy, Z = z.
    """
    z = depth_to_metres(depth, intrinsics).reshape(-1)
    valid = ~np.isnan(z)
    return _pixel_rays(intrinsics)[valid] * z[valid, None]


# --- pixel <-> base_link ---------------------------------------------------------------------------
def pixel_to_base(workspace: WorkspaceConfig, uv, height_m=0.0) -> np.ndarray:
    """(..., 2) height-map pixels (+ height above the table, scalar or (...)) -> (..., 3) base_link points."""
    xy = workspace.pixel_to_table(uv)
    z = np.broadcast_to(np.asarray(height_m, dtype=np.float64), xy.shape[:-1])
    return workspace.table_to_base(np.concatenate([xy, z[..., None]], axis=-1))


def base_to_pixel(workspace: WorkspaceConfig, xyz) -> np.ndarray:
    """(..., 3) base_link points -> (..., 2) float height-map pixels (the point's height is dropped)."""
    return workspace.table_to_pixel(workspace.base_to_table(xyz)[..., :2])


# --- the height map --------------------------------------------------------------------------------
_NEIGHBOURS = np.ones((3, 3), np.uint8)  # 8-neighbourhood for the hole fill


@dataclass(frozen=True)
class HeightMapObservation:
    """An observation: ``height`` (S, S) float32 metres above the table, ``mask`` (S, S) uint8 0/255
    cloth pixels, ``observed`` (S, S) bool: pixels with a depth reading or filled from one nearby
    (the rest read 0 height: nothing is known there)."""

    height: np.ndarray
    mask: np.ndarray
    observed: np.ndarray


class HeightMapper:
    """Turns depth images of one camera into :class:`HeightMapObservation`\\ s of the workspace ROI.

    Per frame: back-project every valid depth pixel, move it into the table frame, keep the points
    inside the ROI and below ``max_height_m``, and take the highest point per map pixel (the top
    surface, which is what a top-down observation shows). A 512x424 image over a 2.5 mm grid leaves
    map pixels with no point (the depth pixels' footprint at 0.9 m is ~2.46 mm, so the grids alias;
    the sensor drops pixels; raised objects hide the table behind them): those within
    ``max_fill_px`` of a reading are filled from it (see the loop below). Heights below the cloth
    threshold are sensor noise on the flat table and are set to 0, so that sim and real maps agree
    off the cloth; negative heights go with them.
    """

    def __init__(self, intrinsics: CameraIntrinsics, extrinsics: CameraExtrinsics, workspace: WorkspaceConfig,
                 mask_threshold_m: float, config: HeightMapConfig | None = None):
        if not (_finite(mask_threshold_m) and mask_threshold_m > 0.0):
            raise PerceptionInputError(f"mask_threshold_m must be a finite number > 0, got {mask_threshold_m!r}")
        self.intrinsics = intrinsics
        self.extrinsics = extrinsics
        self.workspace = workspace
        self.mask_threshold_m = float(mask_threshold_m)
        self.config = config or HeightMapConfig()
        self._rows, self._cols = self._roi_window()
        # Table frame <- optical frame, folded into per-pixel rays once: point = origin + z * ray.
        rotation_table_camera = workspace.table_rotation_in_base.T @ extrinsics.rotation
        self._origin_table = workspace.base_to_table(extrinsics.position)
        rays = _pixel_rays(intrinsics).reshape(intrinsics.height, intrinsics.width, 3)[self._rows, self._cols]
        self._rays_table = rays.reshape(-1, 3) @ rotation_table_camera.T
        self._shape = (workspace.image_size_px, workspace.image_size_px)

    def _roi_window(self) -> tuple[slice, slice]:
        """The rows and columns of the depth image that can see the ROI box (table to max_height_m).

        A pinhole maps a convex box into the convex hull of its projected corners, so the corners'
        bounding box holds every useful pixel; only those are back-projected (~1/5 of the image at
        0.9 m). If a corner lies behind the camera the whole image is used.
        """
        half = self.workspace.roi_side_m / 2.0
        corners_table = np.array([[x, y, z] for x in (-half, half) for y in (-half, half)
                                  for z in (0.0, self.config.max_height_m)])
        corners_camera = self.extrinsics.base_to_camera(self.workspace.table_to_base(corners_table))
        width, height = self.intrinsics.width, self.intrinsics.height
        if np.any(corners_camera[:, 2] <= 0.0):
            return slice(0, height), slice(0, width)
        uv = self.intrinsics.project(corners_camera)
        u0, v0 = np.clip(np.floor(uv.min(axis=0)).astype(int) - 1, 0, [width, height])
        u1, v1 = np.clip(np.ceil(uv.max(axis=0)).astype(int) + 2, 0, [width, height])
        return slice(v0, v1), slice(u0, u1)

    @classmethod
    def from_config(cls, kinect: KinectConfig, workspace: WorkspaceConfig,
                    extrinsics: CameraExtrinsics | None = None) -> "HeightMapper":
        """For the depth stream of camera.yaml; ``extrinsics`` overrides the configured mount."""
        return cls(kinect.depth.intrinsics, extrinsics or kinect.mount.extrinsics, workspace,
                   kinect.mask_threshold_m, kinect.height_map)

    def __call__(self, depth) -> HeightMapObservation:
        z = depth_to_metres(depth, self.intrinsics)[self._rows, self._cols].reshape(-1, 1)
        points = self._origin_table + self._rays_table * z  # NaN rows where there is no reading
        uv = np.floor(self.workspace.table_to_pixel(points[:, :2]) + 0.5)
        size = self.workspace.image_size_px
        # NaN compares False, so pixels without a reading drop out here too
        keep = (uv[:, 0] >= 0) & (uv[:, 0] < size) & (uv[:, 1] >= 0) & (uv[:, 1] < size) \
            & (points[:, 2] <= self.config.max_height_m)
        uv, heights = uv[keep].astype(np.int64), points[keep, 2].astype(np.float32)

        height = np.full(size * size, -np.inf, dtype=np.float32)
        np.maximum.at(height, uv[:, 1] * size + uv[:, 0], heights)
        height = height.reshape(self._shape)
        observed = np.isfinite(height)
        if not observed.any():
            raise PerceptionInputError(
                f"no depth point falls inside the {self.workspace.roi_side_m} m workspace ROI below "
                f"{self.config.max_height_m} m: check the extrinsics and the workspace pose")
        height[~observed] = 0.0

        # Grow readings into holes one ring per step, each hole taking its lowest observed
        # 8-neighbour (a min filter, cv2.erode): a dropout amid a flat patch gets about its
        # neighbours' height, and a hole in the occlusion shadow behind a raised object, which is
        # hidden because something nearer the camera stands at another (x, y), gets the lower side
        # instead of spreading the occluder's top (and its mask) over it.
        for _ in range(self.config.max_fill_px):
            lowest = cv2.erode(np.where(observed, height, np.inf).astype(np.float32), _NEIGHBOURS,
                               borderType=cv2.BORDER_REPLICATE)
            holes = ~observed & np.isfinite(lowest)
            if not holes.any():
                break
            height[holes] = lowest[holes]
            observed = observed | holes

        # A 3x3 median removes the salt-and-pepper of single noisy samples (a flat towel's ~8 mm
        # top sits only ~2.5 sigma above the 5.5 mm threshold, so ~2 % of its pixels would drop out
        # of the mask) while keeping the towel's edges where they are.
        height = np.where(observed, cv2.medianBlur(height, 3), np.float32(0.0))
        cloth = height > self.mask_threshold_m
        height[~cloth] = 0.0
        return HeightMapObservation(height=height, mask=cloth.astype(np.uint8) * 255, observed=observed)
