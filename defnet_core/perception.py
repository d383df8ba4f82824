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
    """The depth sensor's errors, as the simulated Kinect adds them.

    The height mapper does not read these: it estimates each frame's noise from the frame itself
    (:class:`HeightMapper`), because the real sensor's noise is not known exactly and the simulator
    draws a different sigma per episode (:meth:`sim_bridge.kinect.SimKinect.reseed`).
    """

    sigma_mm: float = 1.0            # Gaussian noise along the optical axis
    quantisation_mm: float = 1.0     # readings are rounded to multiples of this (>= 1: the image is uint16 mm)
    missing_fraction: float = 0.005  # share of pixels reported as 0 (no reading) at random
    min_range_m: float = 0.5         # the Kinect V2 reports 0 outside its working range
    max_range_m: float = 4.5
    flying_pixel_fraction: float = 0.5     # share of the pixels next to a depth edge that read a mixed depth
    flying_pixel_min_step_mm: float = 5.0  # a depth edge: the 3x3 neighbourhood spans more than this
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
        require(_finite(self.flying_pixel_fraction) and 0.0 <= self.flying_pixel_fraction <= 1.0,
                f"flying_pixel_fraction must be in [0, 1], got {self.flying_pixel_fraction!r}")
        require(_finite(self.flying_pixel_min_step_mm) and 0.0 <= self.flying_pixel_min_step_mm <= 1000.0,
                f"flying_pixel_min_step_mm must be in [0, 1000] mm, got {self.flying_pixel_min_step_mm!r}")
        require(isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed >= 0,
                f"seed must be an int >= 0, got {self.seed!r}")


def _is_int(value, low: int, high: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and low <= value <= high


@dataclass(frozen=True)
class HeightMapConfig:
    """How a depth image becomes a height map and its cloth mask (see :class:`HeightMapper`)."""

    # Cloth in a clean height map (this mapper's output, a goal array, a decoded sub-goal): height
    # above this. The mapper's own per-frame threshold is estimated from the frame's noise and
    # capped here, so what a clean-map reader calls cloth lies within the frame's mask (up to the
    # mask's clean-up), even in a frame whose noise estimate is inflated (an arm's edges).
    mask_threshold_m: float = 0.0055
    max_height_m: float = 0.25             # points higher (the gripper, the arm) are not part of the scene
    max_fill_px: int = 2                   # holes this close to a reading are filled; farther ones stay unobserved
    median_px: int = 5                     # median filter of the height map before thresholding: 1 (none), 3 or 5
    noise_sigmas: float = 5.0              # frame threshold = this many sigmas of the filtered map's noise
    grow_fraction: float = 0.5             # the mask grows from pixels above the frame threshold into
                                           # those above this fraction of it
    min_threshold_m: float = 0.002         # the frame threshold's floor (2 steps of the 1 mm depth readings)
    min_blob_px: int = 25                  # cloth blobs and holes in the cloth smaller than this are noise

    def __post_init__(self):
        require(_finite(self.mask_threshold_m) and 0.0 < self.mask_threshold_m < 0.1,
                f"mask_threshold_m must be in (0, 0.1) m, got {self.mask_threshold_m!r}")
        require(_finite(self.max_height_m) and 0.0 < self.max_height_m <= 2.0,
                f"max_height_m must be in (0, 2] m, got {self.max_height_m!r}")
        require(_is_int(self.max_fill_px, 0, 10), f"max_fill_px must be an int in [0, 10], got {self.max_fill_px!r}")
        require(self.median_px in (1, 3, 5) and _is_int(self.median_px, 1, 5),
                f"median_px must be 1, 3 or 5, got {self.median_px!r}")
        require(_finite(self.noise_sigmas) and 0.0 <= self.noise_sigmas <= 20.0,
                f"noise_sigmas must be in [0, 20], got {self.noise_sigmas!r}")
        require(_finite(self.grow_fraction) and 0.0 < self.grow_fraction <= 1.0,
                f"grow_fraction must be in (0, 1], got {self.grow_fraction!r}")
        require(_finite(self.min_threshold_m) and 0.0 < self.min_threshold_m <= self.mask_threshold_m,
                f"min_threshold_m must be in (0, mask_threshold_m = {self.mask_threshold_m!r}] m, "
                f"got {self.min_threshold_m!r}")
        require(_is_int(self.min_blob_px, 0, 10_000),
                f"min_blob_px must be an int in [0, 10000], got {self.min_blob_px!r}")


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
        """Cloth in a clean height map: height above this (``height_map.mask_threshold_m``)."""
        return self.height_map.mask_threshold_m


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
_NEIGHBOURS = np.ones((3, 3), np.uint8)    # 8-neighbourhood: the hole fill, the mask's opening
_EDGE_WINDOW = np.ones((5, 5), np.uint8)   # the cloth within 2 px of a pixel (its local top)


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

    Per frame:

    1. Top surface. Back-project every valid depth pixel, move it into the table frame, keep the
       points inside the ROI and below ``max_height_m``, and take the highest point per map pixel
       (what a top-down observation shows). A 512x424 image over a 2.5 mm grid leaves map pixels
       with no point (the depth pixels' footprint at 0.9 m is ~2.46 mm, so the grids alias; the
       sensor drops pixels; raised objects hide the table behind them): those within
       ``max_fill_px`` of a reading are filled from it (:meth:`_fill_holes`).
    2. Median filter (``median_px``, 5x5 by default). A Kinect V2 at 0.9 m has 1-3 mm of depth
       noise, plus flying pixels (mixed depths) along every depth edge, against a towel layer of a
       few mm (8 mm in the simulator, 3-5 mm for a real towel). The median of 25 samples spreads
       ~0.3 of their sigma, ignores up to 12 outliers (a 1 px band of flying pixels along an edge
       does not move it) and keeps steps where they are: a straight edge stays exactly in place,
       a right-angled corner loses its corner pixel and the two beside it. One frame filtered this
       way is as quiet as ~10 averaged frames, without their latency or the blur of a towel that
       moves, and one depth frame stays one observation, sim and real alike.
    3. Threshold from the frame's own noise. The raw map's noise sigma is estimated from its
       residual to the filtered map (:meth:`_noise_sigma`: flat table and flat cloth carry the
       same noise, edges are few and clipped), scaled to the filtered map's
       (:data:`MEDIAN_NOISE_RATIO`), and the seed threshold is ``noise_sigmas`` of that, at least
       ``min_threshold_m`` (the 1 mm steps of the readings and a table calibrated to ~1 mm) and at
       most ``mask_threshold_m``: 2 mm at sigma 1 mm, 3.1 mm at 2 mm, 4.5 mm at 3 mm. No sigma is
       taken from the configuration: the simulator draws one per episode, and the real sensor's
       is not known exactly (it varies with range, surface and temperature).
    4. Hysteresis and clean-up (:meth:`_hysteresis`, :meth:`_clean_mask`): the mask grows from the
       seeds into pixels above half the threshold, and its outline sits at the half-height of the
       edge beside it; a 3x3 opening removes specks and 1 px spurs, cloth blobs smaller than
       ``min_blob_px`` are dropped (noise peaks, flying pixels around an arm) and holes smaller
       than that are filled (a dropout cluster inside the towel).

    The height map returned is the filtered one on the mask (>= 0) and 0 elsewhere: at 3 mm of
    noise the raw map's pixels scatter by 40 % of a simulated 7.5 mm layer, the filtered map's by
    12 %, so the layer steps the models must read stay steps (a folded corner's two layers read
    1 and 2 layers at 99 % of their pixels, test_perception.py). Off the cloth it is 0, so that sim
    and real maps agree there.

    Smallest layer resolved (a 0.3 m square masked with IoU >= 0.95, flying pixels on; measured
    by test_perception.py): 4 mm at sigma 1 and 2 mm, 5 mm at 3 mm; the 8 mm simulated layer at
    all three. A 3 mm real towel needs the raw map at ~1 mm of noise and the floor at 1.5 mm
    (then 3 mm layers give IoU 0.99): at 2-3 mm of sensor noise that is the mean of 4-9 frames of
    the resting towel before the map (it does not move between actions), and a table calibrated
    to well under 1 mm, since the floor is what keeps a table offset out of the mask.
    """

    # The filtered map's noise sigma / the raw map's, by median_px. The median of k x k i.i.d.
    # samples spreads sqrt(pi / 2) sigma / k (0.25 for k = 5); measured on the simulated Kinect's
    # table at sigma 2-4 mm it is 0.31 (k = 5) and 0.5 (k = 3), because filled pixels repeat a
    # neighbour; at 1 mm the 1 mm rounding makes it smaller, so the ratio errs on the safe side.
    MEDIAN_NOISE_RATIO = {1: 1.0, 3: 0.5, 5: 0.31}
    # sigma clipping of the residual: beyond 4 sigma lie edges, flying pixels and dropouts, not noise
    _CLIP_SIGMAS = 4.0

    def __init__(self, intrinsics: CameraIntrinsics, extrinsics: CameraExtrinsics, workspace: WorkspaceConfig,
                 config: HeightMapConfig | None = None):
        if config is not None and not isinstance(config, HeightMapConfig):
            raise PerceptionInputError(f"config must be a HeightMapConfig or None, got {config!r} (the cloth "
                                       "threshold is estimated per frame; HeightMapConfig.mask_threshold_m caps it)")
        self.intrinsics = intrinsics
        self.extrinsics = extrinsics
        self.workspace = workspace
        self.config = config or HeightMapConfig()
        self._rows, self._cols = self._roi_window()
        # Table frame <- optical frame, folded into per-pixel rays once: point = origin + z * ray.
        # The map pixel (u, v) is affine in the table point (table_to_pixel: a scale and an offset),
        # so u, v and the height are each affine in the depth z: a + b z per depth pixel, float32.
        rotation_table_camera = workspace.table_rotation_in_base.T @ extrinsics.rotation
        origin = workspace.base_to_table(extrinsics.position)
        rays = _pixel_rays(intrinsics).reshape(intrinsics.height, intrinsics.width, 3)[self._rows, self._cols]
        rays = rays.reshape(-1, 3) @ rotation_table_camera.T
        uv_at_0 = workspace.table_to_pixel(np.broadcast_to(origin[:2], rays[:, :2].shape))
        uv_per_m = workspace.table_to_pixel(origin[:2] + rays[:, :2]) - uv_at_0
        self._u = (uv_at_0[:, 0].astype(np.float32), uv_per_m[:, 0].astype(np.float32))
        self._v = (uv_at_0[:, 1].astype(np.float32), uv_per_m[:, 1].astype(np.float32))
        self._h = (np.float32(origin[2]), rays[:, 2].astype(np.float32))
        self._shape = (workspace.image_size_px, workspace.image_size_px)
        # the last frame's estimates, for diagnostics: raw-map noise sigma and cloth threshold (m)
        self.last_noise_sigma_m = float("nan")
        self.last_threshold_m = float("nan")

    @property
    def mask_threshold_m(self) -> float:
        """Cloth in a clean height map (the cap of the per-frame threshold)."""
        return self.config.mask_threshold_m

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
        return cls(kinect.depth.intrinsics, extrinsics or kinect.mount.extrinsics, workspace, kinect.height_map)

    def _top_surface(self, depth) -> tuple[np.ndarray, np.ndarray]:
        """The highest point per map pixel (float32 m, 0 where none) and where there was one."""
        z = depth_to_metres(depth, self.intrinsics)[self._rows, self._cols].reshape(-1)
        # the map pixel of each point (pixel centres at integers); NaN where there is no reading
        columns = np.floor(self._u[0] + self._u[1] * z + np.float32(0.5))
        rows = np.floor(self._v[0] + self._v[1] * z + np.float32(0.5))
        heights = self._h[0] + self._h[1] * z
        size = self.workspace.image_size_px
        # NaN compares False, so pixels without a reading drop out here too
        keep = (columns >= 0) & (columns < size) & (rows >= 0) & (rows < size) & (heights <= self.config.max_height_m)
        index = rows[keep].astype(np.intp) * size + columns[keep].astype(np.intp)
        height = np.full(size * size, -np.inf, dtype=np.float32)
        np.maximum.at(height, index, heights[keep])
        height = height.reshape(self._shape)
        measured = np.isfinite(height)
        if not measured.any():
            raise PerceptionInputError(
                f"no depth point falls inside the {self.workspace.roi_side_m} m workspace ROI below "
                f"{self.config.max_height_m} m: check the extrinsics and the workspace pose")
        height[~measured] = 0.0
        return height, measured

    def _fill_holes(self, height: np.ndarray, measured: np.ndarray) -> np.ndarray:
        """Grow readings into holes one ring per step, each hole taking its lowest observed
        8-neighbour (a min filter, cv2.erode): a dropout amid a flat patch gets about its
        neighbours' height, and a hole in the occlusion shadow behind a raised object, which is
        hidden because something nearer the camera stands at another (x, y), gets the lower side
        instead of spreading the occluder's top (and its mask) over it. Returns ``observed``."""
        observed = measured.copy()
        for _ in range(self.config.max_fill_px):
            lowest = cv2.erode(np.where(observed, height, np.inf).astype(np.float32), _NEIGHBOURS,
                               borderType=cv2.BORDER_REPLICATE)
            holes = ~observed & np.isfinite(lowest)
            if not holes.any():
                break
            height[holes] = lowest[holes]
            observed |= holes
        return observed

    def _noise_sigma(self, raw: np.ndarray, filtered: np.ndarray, measured: np.ndarray) -> float:
        """The raw map's noise sigma (m), from its residual to the filtered map where measured.

        Sigma-clipped RMS: start from the plain RMS (inflated by edges and flying pixels), then
        three times keep the residuals within 4 sigmas of 0 and take their RMS. Unlike the MAD it is
        not stuck on the 1 mm steps of the depth readings (at sigma ~1 mm most residuals are 0 or
        +-1 mm exactly, so their median absolute value jumps between the two).
        """
        residual = (raw - filtered)[measured]
        squared = residual * residual
        mean_square = float(squared.mean()) if squared.size else 0.0
        for _ in range(3):
            inside = squared <= (self._CLIP_SIGMAS ** 2) * mean_square
            if not inside.any():
                break
            mean_square = float(squared[inside].mean())
        return math.sqrt(mean_square)

    def _hysteresis(self, filtered: np.ndarray, threshold: float) -> np.ndarray:
        """Cloth: the pixels above ``threshold`` (seeds) and, 8-connected to them, those above the
        low threshold (``grow_fraction`` of it, at least ``min_threshold_m``); a pixel that is no
        seed, or lies within 2 px of the table (at or below the low threshold), counts only if it
        stands above half of the highest cloth within 2 px.

        Growing from seeds masks a layer too thin for every pixel to clear the seed threshold. The
        half-height rule puts the outline where a step edge is, at half its height: next to a step
        the median's window holds the step's top too, so the table pixel just outside it reads the
        upper tail of the table's noise (~1 sigma high), and the flying pixels of a tall edge (a
        50 mm box reads 6-12 mm beside it) would otherwise grow the mask outwards. It applies only
        near the table, so the single layer beside a fold's second layer is not cut.
        """
        seeds = filtered > threshold
        if not seeds.any():
            return seeds
        low = min(max(self.config.grow_fraction * threshold, self.config.min_threshold_m), threshold)
        above = filtered > low
        top = cv2.dilate(np.where(above, filtered, np.float32(0.0)), _EDGE_WINDOW)
        near_table = cv2.dilate((~above).astype(np.uint8), _EDGE_WINDOW) > 0
        candidates = above & ((filtered > np.float32(0.5) * top) | (seeds & ~near_table))
        count, labels = cv2.connectedComponents(candidates.astype(np.uint8), connectivity=8)
        keep = np.zeros(count, bool)
        keep[labels[seeds]] = True
        keep[0] = False
        return keep[labels]

    def _clean_mask(self, cloth: np.ndarray) -> np.ndarray:
        mask = cv2.morphologyEx(cloth.astype(np.uint8), cv2.MORPH_OPEN, _NEIGHBOURS)
        min_blob = self.config.min_blob_px
        if min_blob <= 1:
            return mask > 0
        count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        keep = stats[:, cv2.CC_STAT_AREA] >= min_blob
        keep[0] = False  # label 0 is the background
        cloth = keep[labels]
        # holes: background components (4-connected, the complement of 8-connected cloth) too small to be table
        count, labels, stats, _ = cv2.connectedComponentsWithStats((~cloth).astype(np.uint8), connectivity=4)
        small = stats[:, cv2.CC_STAT_AREA] < min_blob
        small[0] = False  # label 0 is the cloth here
        return cloth | small[labels]

    def __call__(self, depth) -> HeightMapObservation:
        raw, measured = self._top_surface(depth)
        observed = self._fill_holes(raw, measured)
        k = self.config.median_px
        filtered = cv2.medianBlur(raw, k) if k > 1 else raw.copy()
        filtered[~observed] = 0.0
        sigma = self._noise_sigma(raw, filtered, measured)
        threshold = min(max(self.config.noise_sigmas * self.MEDIAN_NOISE_RATIO[k] * sigma, self.config.min_threshold_m),
                        self.config.mask_threshold_m)
        self.last_noise_sigma_m, self.last_threshold_m = sigma, threshold
        cloth = self._clean_mask(self._hysteresis(filtered, threshold))
        # a filled hole in the cloth may hold a table reading a little below 0: heights are >= 0
        height = np.where(cloth, np.maximum(filtered, np.float32(0.0)), np.float32(0.0))
        return HeightMapObservation(height=height, mask=cloth.astype(np.uint8) * 255, observed=observed)
