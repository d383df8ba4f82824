"""A simulated Kinect V2: depth 512x424 uint16 mm and colour 960x540 bgr8, rendered offscreen by MuJoCo.

The streams are what kinect2_bridge publishes on ``/kinect2/sd/image_depth_rect`` and
``/kinect2/qhd/image_color_rect`` (REFERENCE.md, "Kinect V2"), with the intrinsics and noise of
config/camera.yaml, so :class:`defnet_core.perception.HeightMapper` treats sim and real alike.

MuJoCo facts this relies on (mujoco 4.0.1, checked by test/sim_bridge/test_kinect.py):
- The MuJoCo world frame is the UR5's ``base_link`` (the cloth scene is built that way).
- A MuJoCo camera looks along its -z with x right and y up; the optical frame is the same with y
  and z negated.
- ``mujoco.Renderer``'s depth render is z-depth in metres along the view axis (it inverts the
  OpenGL projection), the same quantity the Kinect reports, so no ray-length correction is needed.
- Cameras do take intrinsics (``focalpixel``, ``principalpixel``, ``sensorsize``, ``resolution``),
  and honour the principal point, with ``principalpixel`` = ((W - 1)/2 - cx, (H - 1)/2 - cy) in
  camera_info terms (measured: a positive value moves the image of the optical axis left / up).
  A model camera holds one set, though, and the two streams need two, so :class:`SimKinect` sets
  the renderer's frustum from each stream's (fx, fy, cx, cy) itself, whatever ``fovy`` or
  intrinsics the model's camera has; :func:`kinect_camera_mjcf` writes the depth stream's, so a
  plain viewer of that camera sees what the depth stream sees.
"""

from __future__ import annotations

import dataclasses
import numbers

import cv2
import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from defnet_core.perception import CameraExtrinsics, CameraIntrinsics, DepthNoiseModel, KinectConfig

# MuJoCo camera axes (x right, y up, looking along -z) -> optical axes (x right, y down, z forward).
_MUJOCO_TO_OPTICAL = np.diag([1.0, -1.0, -1.0])


def camera_extrinsics(model: mujoco.MjModel, data: mujoco.MjData, camera_name: str = "kinect") -> CameraExtrinsics:
    """``T_base_camera`` of the named MuJoCo camera's optical frame, from ``data`` (after mj_forward)."""
    camera_id = _camera_id(model, camera_name)
    rotation_mujoco = data.cam_xmat[camera_id].reshape(3, 3)
    if not np.allclose(rotation_mujoco @ rotation_mujoco.T, np.eye(3), atol=1e-6):
        raise ValueError(f"camera {camera_name!r} has no pose in data yet (cam_xmat={rotation_mujoco.tolist()}): "
                         "call mujoco.mj_forward first")
    T = np.eye(4)
    T[:3, :3] = rotation_mujoco @ _MUJOCO_TO_OPTICAL
    T[:3, 3] = data.cam_xpos[camera_id]
    return CameraExtrinsics(T)


def mujoco_camera_pose(extrinsics: CameraExtrinsics) -> tuple[np.ndarray, np.ndarray]:
    """An optical frame's pose in base_link -> the MJCF camera's ``pos`` and ``quat`` (w, x, y, z)."""
    rotation_mujoco = extrinsics.rotation @ _MUJOCO_TO_OPTICAL
    return extrinsics.position.copy(), Rotation.from_matrix(rotation_mujoco).as_quat(scalar_first=True)


# Any sensor size works (MuJoCo takes focal length = focalpixel * sensorsize / resolution); this
# is the Kinect V2 IR sensor's 10 um pixel pitch.
_PIXEL_PITCH_M = 10e-6


def kinect_camera_mjcf(config: KinectConfig, name: str = "kinect") -> str:
    """The ``<camera>`` element (child of ``<worldbody>``) that mounts the configured Kinect.

    It carries the depth stream's intrinsics in MuJoCo's terms (see the module docstring), so
    viewers of the camera see the depth stream's image; :class:`SimKinect` sets each stream's
    intrinsics itself.
    """
    pos, quat = mujoco_camera_pose(config.mount.extrinsics)
    k = config.depth.intrinsics
    principal = ((k.width - 1) / 2 - k.cx, (k.height - 1) / 2 - k.cy)
    return (f'<camera name="{name}" mode="fixed" pos="{pos[0]:.9g} {pos[1]:.9g} {pos[2]:.9g}" '
            f'quat="{quat[0]:.9g} {quat[1]:.9g} {quat[2]:.9g} {quat[3]:.9g}" '
            f'resolution="{k.width} {k.height}" focalpixel="{k.fx:.9g} {k.fy:.9g}" '
            f'principalpixel="{principal[0]:.9g} {principal[1]:.9g}" '
            f'sensorsize="{k.width * _PIXEL_PITCH_M:.9g} {k.height * _PIXEL_PITCH_M:.9g}"/>')


def apply_depth_noise(depth_m: np.ndarray, noise: DepthNoiseModel, rng: np.random.Generator) -> np.ndarray:
    """Ideal z-depth (metres) -> a Kinect-like uint16 millimetre image.

    Gaussian noise along the axis, rounding to the quantisation step, 0 outside the working range
    (judged on the true depth, as the sensor's range gate is), 0 at a random ``missing_fraction``
    of pixels, and flying pixels at depth edges (:func:`flying_pixel_depth`). The draws come from
    ``rng`` in a fixed order (noise, dropouts, then the flying pixels' draws), so a seeded generator
    repeats frames, and with ``flying_pixel_fraction`` 0 the frames are those of the model without
    flying pixels.
    """
    depth_m = np.asarray(depth_m, dtype=np.float32)
    gaussian = rng.standard_normal(depth_m.shape, dtype=np.float32)
    missing = rng.random(depth_m.shape, dtype=np.float32) < noise.missing_fraction
    out_of_range = (depth_m < noise.min_range_m) | (depth_m > noise.max_range_m)
    seen = flying_pixel_depth(depth_m, noise, rng, in_range=~out_of_range)
    # in units of the quantisation step, float32 (exact to ~1e-4 mm at 4.5 m)
    noisy_steps = seen * np.float32(1000.0 / noise.quantisation_mm)
    noisy_steps += np.float32(noise.sigma_mm / noise.quantisation_mm) * gaussian
    noisy_mm = np.rint(noisy_steps) * np.float32(noise.quantisation_mm)
    depth_mm = np.clip(np.rint(noisy_mm), 0, np.iinfo(np.uint16).max).astype(np.uint16)
    depth_mm[missing | out_of_range] = 0
    return depth_mm


_EDGE_WINDOW = np.ones((3, 3), np.uint8)  # "within one pixel of the edge": the 8-neighbourhood


def flying_pixel_depth(depth_m: np.ndarray, noise: DepthNoiseModel, rng: np.random.Generator,
                       in_range: np.ndarray | None = None) -> np.ndarray:
    """Ideal z-depth with the Kinect's flying pixels: float32 metres, same shape.

    A time-of-flight pixel whose footprint (blurred by the lens) straddles a depth edge receives
    light from both surfaces and reports a phase, hence a depth, between them. Modelled simply: a
    pixel whose 3x3 neighbourhood spans more than ``flying_pixel_min_step_mm`` (the nearest and
    farthest ideal depth around it, both in range) reads, with probability
    ``flying_pixel_fraction``, ``near + w (far - near)`` with ``w`` uniform in [0, 1]. Pixels away
    from edges are untouched, so a flying pixel always lies between the two sides of its edge.
    Draws: one uniform per edge pixel for the choice, then one per flying pixel for ``w``.
    """
    depth_m = np.asarray(depth_m, dtype=np.float32)
    if noise.flying_pixel_fraction <= 0.0:
        return depth_m
    near = cv2.erode(depth_m, _EDGE_WINDOW, borderType=cv2.BORDER_REPLICATE)
    far = cv2.dilate(depth_m, _EDGE_WINDOW, borderType=cv2.BORDER_REPLICATE)
    edge = (far - near) > np.float32(noise.flying_pixel_min_step_mm / 1000.0)
    if in_range is not None:
        # a neighbour without a return (out of range, the far plane) mixes no light in
        edge &= cv2.erode(in_range.astype(np.uint8), _EDGE_WINDOW, borderType=cv2.BORDER_REPLICATE) > 0
    rows, cols = np.nonzero(edge)
    flying = rng.random(rows.size) < noise.flying_pixel_fraction
    rows, cols = rows[flying], cols[flying]
    weight = rng.random(rows.size, dtype=np.float32)
    out = depth_m.copy()
    out[rows, cols] = near[rows, cols] + weight * (far[rows, cols] - near[rows, cols])
    return out


def _camera_id(model: mujoco.MjModel, camera_name: str) -> int:
    camera_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera_name)
    if camera_id < 0:
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
        raise ValueError(f"the model has no camera {camera_name!r}; its cameras: {names}")
    return camera_id


def _set_frustum(scene: mujoco.MjvScene, intrinsics: CameraIntrinsics) -> None:
    """Make the OpenGL frustum of ``scene`` the pinhole (fx, fy, cx, cy) of a W x H image.

    The image spans pixel edges u in [-0.5, W - 0.5] and v in [-0.5, H - 0.5] (pixel centres at
    integers); at the near plane n a pixel edge u lies at x = n (u - cx) / fx, and OpenGL's y is up
    while the image's v runs down. Both eyes of the (mono) scene get it: mjr_render averages them.
    """
    for eye in scene.camera:
        near = eye.frustum_near
        left = near * (-0.5 - intrinsics.cx) / intrinsics.fx
        right = near * (intrinsics.width - 0.5 - intrinsics.cx) / intrinsics.fx
        eye.frustum_center = 0.5 * (left + right)
        eye.frustum_width = 0.5 * (right - left)
        eye.frustum_top = near * (intrinsics.cy + 0.5) / intrinsics.fy
        eye.frustum_bottom = near * (intrinsics.cy + 0.5 - intrinsics.height) / intrinsics.fy


class SimKinect:
    """Renders the Kinect's depth and colour streams from ``camera_name`` of a MuJoCo scene.

    Needs an OpenGL context (``MUJOCO_GL=egl`` headless). The model's offscreen buffer is enlarged
    to the colour stream's size if it is smaller (a visual-only setting, read when a renderer is
    made). Depth noise (:func:`apply_depth_noise`: Gaussian, quantisation, dropouts, flying pixels)
    is drawn from a generator seeded by ``config.noise.seed``: two SimKinects with the same seed
    over the same states give identical frames.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, camera_name: str = "kinect",
                 config: KinectConfig | None = None):
        self.model = model
        self.data = data
        self.camera_name = camera_name
        self.camera_id = _camera_id(model, camera_name)
        self.config = config or KinectConfig.load()
        depth, color = self.config.depth.intrinsics, self.config.color.intrinsics
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, depth.width, color.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, depth.height, color.height)
        self._depth_renderer = mujoco.Renderer(model, height=depth.height, width=depth.width)
        self._depth_renderer.enable_depth_rendering()
        self._color_renderer = mujoco.Renderer(model, height=color.height, width=color.width)
        # Shadows and reflections are a rendering effect a depth-based observation never sees; on
        # the CPU (Mesa llvmpipe) they cost ~150 of the ~180 ms of a 960x540 colour frame.
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION):
            self._color_renderer.scene.flags[flag] = False
        self._rng = np.random.default_rng(self.config.noise.seed)
        self._configured_sigma_mm = self.config.noise.sigma_mm

    def reseed(self, seed: int, sigma_mm: float | None = None) -> None:
        """Restart the depth noise from ``seed`` (e.g. one seed per episode, so a resumed data
        generation run draws the same noise for an episode whatever ran before it), with Gaussian
        noise ``sigma_mm`` from now on (None: the sigma of the config this SimKinect was made with,
        camera.yaml's by default, whatever an earlier call set).

        The height mapper does not need to be told: it estimates each frame's noise itself.
        """
        if sigma_mm is None:
            sigma_mm = self._configured_sigma_mm
        elif isinstance(sigma_mm, numbers.Real) and not isinstance(sigma_mm, bool):
            sigma_mm = float(sigma_mm)  # a numpy draw; anything else is refused by DepthNoiseModel
        # validated like camera.yaml's
        noise = dataclasses.replace(self.config.noise, seed=seed, sigma_mm=sigma_mm)
        self.config = dataclasses.replace(self.config, noise=noise)
        self._rng = np.random.default_rng(seed)

    @property
    def extrinsics(self) -> CameraExtrinsics:
        """``T_base_camera`` of the rendered optical frame, as the scene has the camera now."""
        return camera_extrinsics(self.model, self.data, self.camera_name)

    def _render(self, renderer: mujoco.Renderer, intrinsics: CameraIntrinsics) -> np.ndarray:
        renderer.update_scene(self.data, camera=self.camera_id)
        _set_frustum(renderer.scene, intrinsics)
        return renderer.render()

    def render_depth_metres(self) -> np.ndarray:
        """Noise-free z-depth, float32 metres, (424, 512); the far plane where nothing was hit."""
        return self._render(self._depth_renderer, self.config.depth.intrinsics)

    def render_depth(self) -> np.ndarray:
        """The ``16UC1`` depth image: uint16 millimetres with the configured noise, 0 = no reading."""
        return apply_depth_noise(self.render_depth_metres(), self.config.noise, self._rng)

    def render_color(self) -> np.ndarray:
        """The ``bgr8`` colour image (540, 960, 3) uint8."""
        rgb = self._render(self._color_renderer, self.config.color.intrinsics)
        return np.ascontiguousarray(rgb[..., ::-1])

    def close(self) -> None:
        self._depth_renderer.close()
        self._color_renderer.close()

    def __enter__(self) -> "SimKinect":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
