import dataclasses
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from defnet_core.metrics import mask_iou  # noqa: E402
from defnet_core.perception import CameraMountConfig, DepthNoiseModel, HeightMapper, KinectConfig  # noqa: E402
from defnet_core.workspace import WorkspaceConfig  # noqa: E402
from sim_bridge.kinect import (SimKinect, apply_depth_noise, camera_extrinsics, kinect_camera_mjcf,  # noqa: E402
                               mujoco_camera_pose)

WORKSPACE = WorkspaceConfig.load()
# boxes on the table: (centre x, y in the table frame, half sizes x, y, z), all in metres
RED_BOX = (0.08, 0.05, 0.03, 0.02, 0.01)
TALL_BOX = (-0.10, -0.06, 0.02, 0.02, 0.025)


def scene(config: KinectConfig):
    """Table plane at the workspace's table origin, two boxes, the Kinect at its configured mount."""
    boxes = []
    half_yaw = WORKSPACE.table_yaw_in_base / 2  # boxes aligned with the table frame
    for (x, y, hx, hy, hz), rgba in ((RED_BOX, "1 0 0 1"), (TALL_BOX, "0.2 0.2 0.9 1")):
        centre = WORKSPACE.table_to_base([x, y, hz])
        boxes.append(f'<geom type="box" size="{hx} {hy} {hz}" pos="{centre[0]} {centre[1]} {centre[2]}" '
                     f'quat="{np.cos(half_yaw)} 0 0 {np.sin(half_yaw)}" rgba="{rgba}"/>')
    origin = WORKSPACE.table_origin_in_base
    xml = f"""<mujoco><worldbody>
      <light pos="{origin[0]} {origin[1]} 2" dir="0 0 -1"/>
      <geom type="plane" size="1 1 0.01" pos="{origin[0]} {origin[1]} {origin[2]}" rgba="0.8 0.8 0.8 1"/>
      {''.join(boxes)}
      {kinect_camera_mjcf(config)}
    </worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def box_pixel_rect(box):
    """Height-map pixel rows/columns whose centres lie on the box's top face."""
    x, y, hx, hy, _ = box
    (u0, v0), (u1, v1) = WORKSPACE.table_to_pixel([[x - hx, y + hy], [x + hx, y - hy]])
    return int(np.ceil(v0)), int(np.floor(v1)), int(np.ceil(u0)), int(np.floor(u1))


@pytest.fixture(scope="module")
def noiseless():
    config = dataclasses.replace(KinectConfig.load(), noise=DepthNoiseModel(sigma_mm=0.0, missing_fraction=0.0))
    model, data = scene(config)
    with SimKinect(model, data, config=config) as kinect:
        yield kinect


def test_camera_pose_in_the_model_is_the_configured_mount(noiseless):
    configured = noiseless.config.mount.extrinsics.T_base_camera
    np.testing.assert_allclose(noiseless.extrinsics.T_base_camera, configured, atol=1e-9)


def test_tilted_mount_round_trips_through_mjcf():
    tilt = Rotation.from_euler("xyz", [5, -10, 30], degrees=True) * Rotation.from_quat([1.0, 0.0, 0.0, 0.0])
    mount = CameraMountConfig(position_in_base=(0.4, 0.05, 0.85), quaternion_xyzw_in_base=tuple(tilt.as_quat()))
    config = dataclasses.replace(KinectConfig.load(), mount=mount)
    model, data = scene(config)
    np.testing.assert_allclose(camera_extrinsics(model, data).T_base_camera, mount.extrinsics.T_base_camera, atol=1e-7)
    position, quat_wxyz = mujoco_camera_pose(mount.extrinsics)
    np.testing.assert_allclose(position, [0.4, 0.05, 0.85])
    assert quat_wxyz.shape == (4,) and np.linalg.norm(quat_wxyz) == pytest.approx(1.0)


def test_depth_render_is_z_depth_not_ray_length(noiseless):
    depth = noiseless.render_depth_metres()
    assert depth.shape == (424, 512) and depth.dtype == np.float32
    # the corner pixel's ray is ~28 % longer than the axis (|((0-cx)/fx, (0-cy)/fy, 1)| = 1.28),
    # the table is 0.9 m below along the axis: z-depth reads 0.9 there too
    assert depth[0, 0] == pytest.approx(0.9, abs=2e-4)
    assert depth[423, 511] == pytest.approx(0.9, abs=2e-4)
    depth_mm = noiseless.render_depth()
    assert depth_mm.dtype == np.uint16 and depth_mm[0, 0] == 900


def shifted_principal_point(cx, cy):
    base = KinectConfig.load()
    depth_stream = dataclasses.replace(base.depth, intrinsics=dataclasses.replace(base.depth.intrinsics, cx=cx, cy=cy))
    return dataclasses.replace(base, depth=depth_stream, noise=DepthNoiseModel(sigma_mm=0.0, missing_fraction=0.0))


def assert_boxes_where_projected(depth, intrinsics, extrinsics):
    """Each box top covers the pixels the pinhole model projects its corners to, within 1 px."""
    for x, y, hx, hy, hz in (RED_BOX, TALL_BOX):
        top = WORKSPACE.table_to_base([[x - hx, y + hy, 2 * hz], [x + hx, y - hy, 2 * hz]])
        (u0, v0), (u1, v1) = intrinsics.project(extrinsics.base_to_camera(top))
        # pixels reading the top face's depth (0.9 - 2 hz)
        on_top = np.argwhere(np.abs(depth - (0.9 - 2 * hz)) < 1e-3)
        near_box = (np.abs(on_top[:, 1] - (u0 + u1) / 2) < (u1 - u0) / 2 + 5) \
            & (np.abs(on_top[:, 0] - (v0 + v1) / 2) < (v1 - v0) / 2 + 5)
        window = on_top[near_box]
        assert abs(window[:, 1].min() - u0) <= 1.0 and abs(window[:, 1].max() - u1) <= 1.0
        assert abs(window[:, 0].min() - v0) <= 1.0 and abs(window[:, 0].max() - v1) <= 1.0


@pytest.mark.parametrize("cx, cy", [(254.9, 205.4), (200.0, 250.0)])
def test_boxes_render_where_the_intrinsics_project_them(cx, cy):
    """The principal point is honoured: box tops appear at the pixels the pinhole model predicts."""
    config = shifted_principal_point(cx, cy)
    model, data = scene(config)
    with SimKinect(model, data, config=config) as kinect:
        assert_boxes_where_projected(kinect.render_depth_metres(), config.depth.intrinsics, kinect.extrinsics)


def test_mjcf_camera_alone_renders_the_depth_intrinsics():
    """kinect_camera_mjcf's principalpixel convention: a plain renderer of the camera agrees."""
    config = shifted_principal_point(200.0, 250.0)
    model, data = scene(config)
    renderer = mujoco.Renderer(model, height=424, width=512)
    renderer.enable_depth_rendering()
    renderer.update_scene(data, camera="kinect")
    depth = renderer.render()
    renderer.close()
    assert_boxes_where_projected(depth, config.depth.intrinsics, camera_extrinsics(model, data))


def test_perception_round_trip_boxes_land_where_the_workspace_predicts():
    """Rendered noisy depth -> height map: each box at its table_to_pixel pixels, at its height."""
    config = KinectConfig.load()
    model, data = scene(config)
    with SimKinect(model, data, config=config) as kinect:
        depth = kinect.render_depth()
        mapper = HeightMapper.from_config(config, WORKSPACE, kinect.extrinsics)
    observation = mapper(depth)
    expected = np.zeros((200, 200), bool)
    for box in (RED_BOX, TALL_BOX):
        row0, row1, col0, col1 = box_pixel_rect(box)
        expected[row0:row1 + 1, col0:col1 + 1] = True
        rows, cols = np.nonzero(observation.mask[row0 - 5:row1 + 6, col0 - 5:col1 + 6])
        assert abs(rows.min() - 5) <= 1 and abs(rows.max() - 5 - (row1 - row0)) <= 1
        assert abs(cols.min() - 5) <= 1 and abs(cols.max() - 5 - (col1 - col0)) <= 1
        top = observation.height[row0 + 1:row1, col0 + 1:col1]
        assert np.median(top) == pytest.approx(2 * box[4], abs=2e-3)
        # 2 px in from the edges every pixel reads the top: the 5x5 median's window there holds no
        # table; 1 px in, a corner's holds 9 table pixels and the flying pixels of both edges
        assert np.all(np.abs(top[1:-1, 1:-1] - 2 * box[4]) < 5e-3)
    assert mask_iou(observation.mask, expected) > 0.9
    # nothing but the boxes is cloth: the table's noise stays under the threshold
    grown = np.zeros_like(expected)
    for box in (RED_BOX, TALL_BOX):
        row0, row1, col0, col1 = box_pixel_rect(box)
        grown[row0 - 2:row1 + 3, col0 - 2:col1 + 3] = True
    assert not observation.mask[~grown].any()
    assert observation.observed.all()


def test_colour_is_bgr_at_the_colour_intrinsics(noiseless):
    colour = noiseless.render_color()
    assert colour.shape == (540, 960, 3) and colour.dtype == np.uint8
    x, y, _, _, hz = RED_BOX
    u, v = noiseless.config.color.intrinsics.project(
        noiseless.extrinsics.base_to_camera(WORKSPACE.table_to_base([x, y, 2 * hz])))
    blue, green, red = colour[int(round(v)), int(round(u))].astype(int)
    assert red > 200 and blue < 150 and green < 150  # lit red (the highlight lifts green and blue a little)
    table_blue, table_green, table_red = colour[20, 20].astype(int)
    assert abs(table_red - table_blue) < 10  # the grey table is grey


def test_same_seed_same_frames_and_fresh_noise_each_frame():
    config = KinectConfig.load()
    model, data = scene(config)
    with SimKinect(model, data, config=config) as first, SimKinect(model, data, config=config) as second:
        frames_first = [first.render_depth() for _ in range(2)]
        frames_second = [second.render_depth() for _ in range(2)]
    np.testing.assert_array_equal(frames_first[0], frames_second[0])
    np.testing.assert_array_equal(frames_first[1], frames_second[1])
    assert np.any(frames_first[0] != frames_first[1])
    other = dataclasses.replace(config, noise=dataclasses.replace(config.noise, seed=1))
    with SimKinect(model, data, config=other) as reseeded:
        assert np.any(reseeded.render_depth() != frames_first[0])
        reseeded.reseed(config.noise.seed)
        np.testing.assert_array_equal(reseeded.render_depth(), frames_first[0])
        with pytest.raises(ValueError, match="seed must be an int >= 0, got -3"):
            reseeded.reseed(-3)


def test_noise_model_statistics():
    noise = DepthNoiseModel(sigma_mm=2.0, quantisation_mm=2.0, missing_fraction=0.1, min_range_m=0.5, max_range_m=4.5)
    ideal = np.full((400, 500), 0.9)
    ideal[:10] = 0.3      # too close for the sensor
    ideal[10:20] = 5.0    # too far
    depth = apply_depth_noise(ideal, noise, np.random.default_rng(0))
    assert depth.dtype == np.uint16 and depth.shape == ideal.shape
    assert np.all(depth[:20] == 0)
    readings = depth[20:]
    valid = readings > 0
    assert valid.mean() == pytest.approx(0.9, abs=0.005)
    assert np.all(readings[valid] % 2 == 0)  # multiples of the 2 mm step
    error = readings[valid].astype(float) - 900.0
    assert abs(error.mean()) < 0.05
    # Gaussian sigma 2 mm plus uniform rounding over a 2 mm step: sqrt(4 + 4 / 12) = 2.08 mm
    assert error.std() == pytest.approx(np.sqrt(4 + 4 / 12), rel=0.03)
    np.testing.assert_array_equal(depth, apply_depth_noise(ideal, noise, np.random.default_rng(0)))


def step_depth(step_m=0.02, columns=(200, 400)):
    """A 0.9 m plane with a raised band (``step_m`` nearer) over ``columns``: two vertical depth edges."""
    ideal = np.full((40, 500), 0.9, np.float32)
    ideal[:, columns[0]:columns[1]] = 0.9 - step_m
    return ideal


QUIET = DepthNoiseModel(sigma_mm=0.0, missing_fraction=0.0, flying_pixel_fraction=0.5)


def test_flying_pixels_lie_between_the_two_sides_of_an_edge_only():
    depth = apply_depth_noise(step_depth(), QUIET, np.random.default_rng(0)).astype(int)
    # away from the edges every reading is exact (no Gaussian noise here): 900 or 880 mm
    edge_columns = [199, 200, 399, 400]  # within one pixel of an edge: the 3x3 neighbourhood spans it
    rest = np.delete(depth, edge_columns, axis=1)
    assert set(np.unique(rest)) == {880, 900}
    # at the edges a pixel reads either side or, with probability 0.5, a uniform mix of them
    at_edges = depth[:, edge_columns]
    assert at_edges.min() >= 880 and at_edges.max() <= 900
    between = (at_edges > 880) & (at_edges < 900)
    # P(strictly between) = 0.5 x P(the mix does not round to 880 or 900) = 0.5 x 19/20 = 0.475
    assert between.mean() == pytest.approx(0.475, abs=0.06)  # 160 edge pixels: sd 0.04
    assert len(np.unique(at_edges[between])) > 10  # spread over the step, not one value


def test_flying_pixels_need_a_step_above_the_threshold_and_can_be_off():
    # a 3 mm step is under flying_pixel_min_step_mm (5 mm): no pixel changes
    small = apply_depth_noise(step_depth(0.003), QUIET, np.random.default_rng(0))
    np.testing.assert_array_equal(small, np.rint(step_depth(0.003) * 1000).astype(np.uint16))
    # fraction 0: no flying pixels, and no draws for them, so the frames are the plain noise model's
    noisy = dataclasses.replace(QUIET, sigma_mm=2.0, missing_fraction=0.01)
    off = dataclasses.replace(noisy, flying_pixel_fraction=0.0)
    on = apply_depth_noise(step_depth(), noisy, np.random.default_rng(5))
    plain = apply_depth_noise(step_depth(), off, np.random.default_rng(5))
    differs = np.flatnonzero((on != plain).any(axis=0))
    assert set(differs) <= {199, 200, 399, 400} and len(differs) == 4
    # the same generator state gives the same flying pixels
    np.testing.assert_array_equal(on, apply_depth_noise(step_depth(), noisy, np.random.default_rng(5)))


def test_flying_pixels_in_the_rendered_scene_sit_at_the_box_edges(noiseless):
    ideal = noiseless.render_depth_metres()
    config = noiseless.config
    flying = dataclasses.replace(config.noise, flying_pixel_fraction=1.0)  # every edge pixel mixes
    depth = apply_depth_noise(ideal, flying, np.random.default_rng(0)).astype(float) / 1000.0
    changed = np.abs(depth - np.rint(ideal * 1000) / 1000) > 0.0015
    assert changed.sum() > 100
    window = np.ones((3, 3), np.uint8)
    near, far = cv2.erode(ideal, window), cv2.dilate(ideal, window)
    # every changed pixel has a depth edge of more than 5 mm next to it and reads inside its span
    assert np.all(far[changed] - near[changed] > 0.005)
    assert np.all((depth[changed] >= near[changed] - 6e-4) & (depth[changed] <= far[changed] + 6e-4))


def test_reseed_sets_the_noise_sigma_per_episode():
    config = KinectConfig.load()
    model, data = scene(config)
    table = (slice(0, 40), slice(0, 100))  # a corner of the image: table only
    with SimKinect(model, data, config=config) as kinect:
        kinect.reseed(3, sigma_mm=3.0)
        assert kinect.config.noise.sigma_mm == 3.0 and kinect.config.noise.seed == 3
        loud = kinect.render_depth()[table].astype(float)
        # Gaussian 3 mm and the 1 mm rounding: sqrt(9 + 1 / 12) = 3.01 mm (0 = a dropout, no reading)
        assert loud[loud > 0].std() == pytest.approx(3.01, rel=0.1)
        kinect.reseed(3, sigma_mm=np.float64(2.0))  # a numpy draw is fine
        assert kinect.config.noise.sigma_mm == 2.0
        kinect.reseed(3)  # None: back to camera.yaml's sigma
        assert kinect.config.noise.sigma_mm == config.noise.sigma_mm == 1.0
        seed_3 = dataclasses.replace(config, noise=dataclasses.replace(config.noise, seed=3))
        with SimKinect(model, data, config=seed_3) as fresh:
            np.testing.assert_array_equal(kinect.render_depth(), fresh.render_depth())
        with pytest.raises(ValueError, match=r"sigma_mm must be in \[0, 50\] mm, got -1"):
            kinect.reseed(3, sigma_mm=-1.0)
        with pytest.raises(ValueError, match="sigma_mm must be in"):
            kinect.reseed(3, sigma_mm="2")


def test_unknown_camera_and_unforwarded_data_are_errors():
    config = KinectConfig.load()
    model, _ = scene(config)
    with pytest.raises(ValueError, match=r"no camera 'kinect2'; its cameras: \['kinect'\]"):
        SimKinect(model, mujoco.MjData(model), camera_name="kinect2", config=config)
    with pytest.raises(ValueError, match="call mujoco.mj_forward first"):
        camera_extrinsics(model, mujoco.MjData(model))
