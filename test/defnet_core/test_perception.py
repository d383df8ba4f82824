import dataclasses
import math

import cv2
import numpy as np
import pytest
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from defnet_core.config import ConfigError, from_dict
from defnet_core.metrics import mask_iou
from defnet_core.perception import (CameraExtrinsics, CameraIntrinsics, DepthNoiseModel, HeightMapConfig,
                                    HeightMapper, KinectConfig, PerceptionInputError, base_to_pixel, depth_to_metres,
                                    depth_to_points, pixel_to_base)
from defnet_core.workspace import WorkspaceConfig

KINECT_SD = CameraIntrinsics(width=512, height=424, fx=365.5, fy=365.5, cx=254.9, cy=205.4)
LOOK_DOWN_XYZW = (1.0, 0.0, 0.0, 0.0)  # optical z = -base z, x = +x, y = -y


def plane_depth_m(intrinsics, extrinsics, workspace, height_m):
    """Exact z-depth image of the plane ``height_m`` above the table (ray cast by hand)."""
    v, u = np.mgrid[0:intrinsics.height, 0:intrinsics.width]
    rays_camera = np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy,
                            np.ones(u.shape)], axis=-1)
    rotation_table_camera = workspace.table_rotation_in_base.T @ extrinsics.rotation
    rays_table = rays_camera @ rotation_table_camera.T
    origin_table = workspace.base_to_table(extrinsics.position)
    # rays have optical z = 1, so the ray parameter at the hit is the z-depth
    return ((height_m - origin_table[2]) / rays_table[..., 2]).astype(np.float32)


def test_shipped_camera_yaml():
    kinect = KinectConfig.load()
    assert kinect.depth.frame_id == "kinect2_ir_optical_frame"
    assert kinect.color.frame_id == "kinect2_rgb_optical_frame"
    assert (kinect.depth.intrinsics.width, kinect.depth.intrinsics.height) == (512, 424)
    assert (kinect.color.intrinsics.width, kinect.color.intrinsics.height) == (960, 540)
    # qhd = hd (fx 1081.4, cx 959.5, cy 539.5) scaled by 0.5
    assert kinect.color.intrinsics.fx == pytest.approx(1081.4 / 2)
    assert kinect.color.intrinsics.cx == pytest.approx(959.5 / 2)
    # 0.9 m above the workspace's table origin, looking straight down
    workspace = WorkspaceConfig.load()
    T = kinect.mount.extrinsics.T_base_camera
    np.testing.assert_allclose(T[:3, 3], np.add(workspace.table_origin_in_base, [0.0, 0.0, 0.9]))
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)
    # cloth in a clean height map (bare goal arrays, decoded sub-goals): above 5.5 mm; the mapper's
    # own threshold is estimated per frame and capped there
    assert kinect.mask_threshold_m == pytest.approx(0.0055) == kinect.height_map.mask_threshold_m
    assert kinect.noise.flying_pixel_fraction > 0.0  # the simulated Kinect has flying pixels by default


def test_intrinsics_from_camera_info_and_projection_round_trip():
    k = [365.5, 0.0, 254.9, 0.0, 365.5, 205.4, 0.0, 0.0, 1.0]
    intrinsics = CameraIntrinsics.from_camera_info(k, width=512, height=424)
    assert intrinsics == KINECT_SD
    np.testing.assert_allclose(intrinsics.matrix.reshape(-1), k)
    # a point 0.9 m ahead, 0.1 m right, 0.05 m down -> u = 365.5 * 0.1 / 0.9 + 254.9
    np.testing.assert_allclose(intrinsics.project([0.1, 0.05, 0.9]),
                               [254.9 + 365.5 / 9, 205.4 + 365.5 / 18])
    # depth_to_points inverts the projection at a pixel centre
    depth = np.zeros((424, 512), np.uint16)
    depth[300, 100] = 1234
    points = depth_to_points(depth, intrinsics)
    assert points.shape == (1, 3)
    np.testing.assert_allclose(intrinsics.project(points[0]), [100.0, 300.0], atol=1e-9)
    assert points[0, 2] == pytest.approx(1.234)


def test_table_point_to_pixel_to_base_and_back():
    workspace = WorkspaceConfig(table_origin_in_base=(0.5, -0.1, 0.02), table_yaw_in_base=np.pi / 2)
    # table (0.1, 0) is base (0.5, 0.0, 0.02) under a quarter turn; its pixel is u = 139.5, v = 99.5
    uv = base_to_pixel(workspace, [0.5, 0.0, 0.02])
    np.testing.assert_allclose(uv, [139.5, 99.5], atol=1e-9)
    np.testing.assert_allclose(pixel_to_base(workspace, uv), [0.5, 0.0, 0.02], atol=1e-12)
    np.testing.assert_allclose(pixel_to_base(workspace, uv, height_m=0.03), [0.5, 0.0, 0.05], atol=1e-12)
    rng = np.random.default_rng(1)
    pixels = rng.uniform(0, 200, size=(20, 2))
    np.testing.assert_allclose(base_to_pixel(workspace, pixel_to_base(workspace, pixels, 0.01)), pixels, atol=1e-9)


@pytest.mark.parametrize("yaw, tilt_deg", [(0.0, 0.0), (0.7, 8.0)])
def test_flat_plane_reads_its_height_everywhere(yaw, tilt_deg):
    """A plane at a known height, seen by a tilted camera over a yawed table, maps to that height."""
    workspace = WorkspaceConfig(table_origin_in_base=(0.4, 0.1, 0.05), table_yaw_in_base=yaw)
    rotation = Rotation.from_euler("y", tilt_deg, degrees=True) * Rotation.from_quat(LOOK_DOWN_XYZW)
    extrinsics = CameraExtrinsics.from_position_quaternion([0.4, 0.1, 0.95], rotation.as_quat())
    mapper = HeightMapper(KINECT_SD, extrinsics, workspace)
    cloth = mapper(plane_depth_m(KINECT_SD, extrinsics, workspace, 0.012))
    assert cloth.height.shape == (200, 200) and cloth.height.dtype == np.float32
    assert cloth.observed.all()
    np.testing.assert_allclose(cloth.height, 0.012, atol=1e-6)
    assert cloth.mask.dtype == np.uint8 and np.all(cloth.mask == 255)
    # noise-free depth: the frame's noise estimate is 0 and the threshold its 2 mm floor
    # (min_threshold_m); a plane below it is table, reads 0 and nothing is cloth
    assert mapper.last_noise_sigma_m == pytest.approx(0.0, abs=1e-6) and mapper.last_threshold_m == 0.002
    table = mapper(plane_depth_m(KINECT_SD, extrinsics, workspace, 0.0015))
    assert np.all(table.height == 0.0) and np.all(table.mask == 0)


def test_step_edge_lands_on_the_predicted_pixel():
    """Depth pixels seeing a raised region map to the table pixels the workspace mapping predicts."""
    workspace = WorkspaceConfig()
    extrinsics = CameraExtrinsics.from_position_quaternion(np.add(workspace.table_origin_in_base, [0, 0, 0.9]),
                                                           LOOK_DOWN_XYZW)
    depth = plane_depth_m(KINECT_SD, extrinsics, workspace, 0.0)
    # raise every depth pixel whose table-plane point has x > 0.05 to a 20 mm high top (no side walls)
    v, u = np.mgrid[0:424, 0:512]
    x_table = (u - KINECT_SD.cx) / KINECT_SD.fx * 0.9
    raised = x_table * (0.88 / 0.9) > 0.05
    depth[raised] = 0.88
    observation = HeightMapper(KINECT_SD, extrinsics, workspace)(depth)
    # x = 0.05 is the edge between pixels 119 and 120 (centres at 119 and 120)
    assert workspace.table_to_pixel([0.05, 0.0])[0] == pytest.approx(119.5)
    for row in (0, 100, 199):
        columns = np.flatnonzero(observation.mask[row] == 255)
        assert columns.min() == 120 and columns.max() == 199 and len(columns) == 80
    np.testing.assert_allclose(observation.height[:, 122:], 0.02, atol=1e-6)
    np.testing.assert_array_equal(observation.height[:, :118], 0.0)


def test_missing_pixels_are_filled_and_far_gaps_stay_unobserved():
    workspace = WorkspaceConfig()
    extrinsics = CameraExtrinsics.from_position_quaternion([0.45, 0.0, 0.9], LOOK_DOWN_XYZW)
    depth = plane_depth_m(KINECT_SD, extrinsics, workspace, 0.01)
    rng = np.random.default_rng(0)
    depth[rng.random(depth.shape) < 0.3] = 0.0        # 30 % of readings lost, scattered
    depth[:, 300:330] = np.nan                        # an 11 mm wide strip lost entirely at 0.9 m
    mapper = HeightMapper(KINECT_SD, extrinsics, workspace, HeightMapConfig(max_fill_px=2))
    observation = mapper(depth)
    unobserved = ~observation.observed
    # the strip is ~30 px * 2.46 mm = 74 mm = ~30 map columns wide; only its 2-px borders get filled
    columns = np.flatnonzero(unobserved.all(axis=0))
    assert 20 <= len(columns) <= 30
    assert not unobserved[:, :columns.min() - 1].any() and not unobserved[:, columns.max() + 2:].any()
    np.testing.assert_allclose(observation.height[observation.observed], 0.01, atol=1e-5)
    assert np.all(observation.height[unobserved] == 0.0) and np.all(observation.mask[unobserved] == 0)
    without_fill = HeightMapper(KINECT_SD, extrinsics, workspace, HeightMapConfig(max_fill_px=0))(depth)
    assert (~without_fill.observed).sum() > unobserved.sum()


def test_points_above_max_height_are_dropped():
    workspace = WorkspaceConfig()
    extrinsics = CameraExtrinsics.from_position_quaternion([0.45, 0.0, 0.9], LOOK_DOWN_XYZW)
    depth = plane_depth_m(KINECT_SD, extrinsics, workspace, 0.0)
    depth[200:215, 250:265] = 0.5  # something 0.4 m above the table: the gripper
    observation = HeightMapper(KINECT_SD, extrinsics, workspace, HeightMapConfig(max_height_m=0.25))(depth)
    assert observation.height.max() == 0.0 and not observation.mask.any()


def test_uint16_and_float_depth_agree():
    workspace = WorkspaceConfig()
    extrinsics = CameraExtrinsics.from_position_quaternion([0.45, 0.0, 0.9], LOOK_DOWN_XYZW)
    depth_mm = np.full((424, 512), 880, np.uint16)
    depth_mm[::5] = 0
    depth_m = depth_mm.astype(np.float64) / 1000.0
    mapper = HeightMapper(KINECT_SD, extrinsics, workspace)
    a, b = mapper(depth_mm), mapper(depth_m)
    np.testing.assert_allclose(a.height, b.height, atol=1e-6)
    np.testing.assert_array_equal(a.mask, b.mask)
    np.testing.assert_allclose(a.height, 0.02, atol=1e-6)


def test_bad_depth_images_name_the_value():
    with pytest.raises(PerceptionInputError, match=r"shape \(424, 512\).*got \(512, 424\)"):
        depth_to_metres(np.zeros((512, 424), np.uint16), KINECT_SD)
    with pytest.raises(PerceptionInputError, match="dtype must be uint16.*int32"):
        depth_to_metres(np.zeros((424, 512), np.int32), KINECT_SD)
    with pytest.raises(PerceptionInputError, match="no valid pixel"):
        depth_to_metres(np.zeros((424, 512), np.uint16), KINECT_SD)
    with pytest.raises(PerceptionInputError, match="no valid pixel"):
        depth_to_metres(np.full((424, 512), np.nan, np.float32), KINECT_SD)
    negative = np.ones((424, 512), np.float32)
    negative[3, 3] = -0.5
    with pytest.raises(PerceptionInputError, match="-0.5"):
        depth_to_metres(negative, KINECT_SD)
    with pytest.raises(PerceptionInputError, match="inf"):
        depth_to_metres(np.full((424, 512), np.inf, np.float32), KINECT_SD)


def test_camera_looking_away_from_the_roi_is_an_error():
    workspace = WorkspaceConfig()
    looking_up = CameraExtrinsics.from_position_quaternion([0.45, 0.0, 0.9], [0.0, 0.0, 0.0, 1.0])
    mapper = HeightMapper(KINECT_SD, looking_up, workspace)
    with pytest.raises(PerceptionInputError, match="no depth point falls inside the 0.5 m workspace ROI"):
        mapper(np.full((424, 512), 900, np.uint16))


def test_bad_camera_models_name_the_field():
    with pytest.raises(ConfigError, match="fx must be a finite focal length > 0 px, got -1"):
        dataclasses.replace(KINECT_SD, fx=-1.0)
    with pytest.raises(ConfigError, match=r"cx must lie inside the image \[-0.5, 511.5\] px, got 600"):
        dataclasses.replace(KINECT_SD, cx=600.0)
    with pytest.raises(ConfigError, match="width must be an int"):
        dataclasses.replace(KINECT_SD, width=512.5)
    with pytest.raises(PerceptionInputError, match="camera_info k must have 9 numbers, got 4"):
        CameraIntrinsics.from_camera_info([1, 0, 0, 1], 512, 424)
    with pytest.raises(PerceptionInputError, match=r"k must be \[fx 0 cx; 0 fy cy; 0 0 1\]"):
        CameraIntrinsics.from_camera_info([365.5, 0, 254.9, 0, 365.5, 205.4, 0, 0, 2], 512, 424)
    skewed = np.eye(4)
    skewed[0, 1] = 0.3
    with pytest.raises(ConfigError, match="orthonormal"):
        CameraExtrinsics(skewed)
    with pytest.raises(ConfigError, match=r"4x4, got shape \(3, 4\)"):
        CameraExtrinsics(np.eye(4)[:3])
    with pytest.raises(PerceptionInputError, match="norm 1"):
        CameraExtrinsics.from_position_quaternion([0, 0, 1], [0, 0, 0, 2])
    with pytest.raises(ConfigError, match="sigma_mm must be in \\[0, 50\\] mm, got -1"):
        DepthNoiseModel(sigma_mm=-1.0)
    with pytest.raises(ConfigError, match="missing_fraction"):
        DepthNoiseModel(missing_fraction=1.0)
    with pytest.raises(ConfigError, match="flying_pixel_fraction must be in \\[0, 1\\], got 1.5"):
        DepthNoiseModel(flying_pixel_fraction=1.5)
    with pytest.raises(ConfigError, match="median_px must be 1, 3 or 5, got 7"):
        HeightMapConfig(median_px=7)
    with pytest.raises(ConfigError, match=r"min_threshold_m must be in \(0, mask_threshold_m = 0.0055\] m, got 0.01"):
        HeightMapConfig(min_threshold_m=0.01)
    # the threshold is no constructor argument: it is estimated per frame
    with pytest.raises(PerceptionInputError, match="config must be a HeightMapConfig or None, got 0.0055"):
        HeightMapper(KINECT_SD, CameraExtrinsics(np.eye(4)), WorkspaceConfig(), 0.0055)


def test_camera_yaml_typos_and_bad_values_name_the_key():
    from defnet_core.config import load_yaml
    data = load_yaml("camera.yaml")
    data["noise"]["sigma"] = 2.0
    with pytest.raises(ConfigError, match=r"camera.yaml.noise: unknown field\(s\) \['sigma'\]"):
        from_dict(KinectConfig, data, "camera.yaml")
    data = load_yaml("camera.yaml")
    data["mount"]["quaternion_xyzw_in_base"] = [1.0, 1.0, 0.0, 0.0]
    with pytest.raises(ConfigError, match="camera.yaml.mount: quaternion_xyzw_in_base must be .* norm 1"):
        from_dict(KinectConfig, data, "camera.yaml")
    data = load_yaml("camera.yaml")
    data["depth"]["intrinsics"]["fy"] = 0
    with pytest.raises(ConfigError, match="camera.yaml.depth.intrinsics: fy must be"):
        from_dict(KinectConfig, data, "camera.yaml")
    data = load_yaml("camera.yaml")
    data["height_map"]["mask_threshold_m"] = 0.004
    assert from_dict(KinectConfig, data, "camera.yaml").mask_threshold_m == 0.004


def test_a_flat_towel_under_sensor_noise_is_masked_whole():
    # a towel's top 7.5 mm above the table under 1 mm of Gaussian depth noise: the 5x5 median leaves
    # ~0.3 mm of it, the threshold is the 2 mm floor, so no pixel of the (everywhere) towel drops out
    workspace = WorkspaceConfig()
    extrinsics = CameraExtrinsics.from_position_quaternion([0.45, 0.0, 0.9], LOOK_DOWN_XYZW)
    depth_m = plane_depth_m(KINECT_SD, extrinsics, workspace, 0.0075)
    noisy = depth_m + np.random.default_rng(1).normal(0.0, 0.001, depth_m.shape)
    observation = HeightMapper(KINECT_SD, extrinsics, workspace)(noisy)
    assert np.count_nonzero(observation.mask) >= 0.999 * observation.mask.size


# --- the observation under 1-3 mm of depth noise and flying pixels ---------------------------------
def raised_square_depth(extrinsics, workspace, layer_m, half_side_m=0.15):
    """Exact z-depth of the table with a square of side 2 half_side_m, ``layer_m`` thick, at its
    centre (a towel of that thickness; no side walls): each ray meets the top or the table."""
    table = plane_depth_m(KINECT_SD, extrinsics, workspace, 0.0)
    top = plane_depth_m(KINECT_SD, extrinsics, workspace, layer_m)
    v, u = np.mgrid[0:KINECT_SD.height, 0:KINECT_SD.width]
    x = (u - KINECT_SD.cx) / KINECT_SD.fx * top  # optical x = table x, optical y = -table y here
    y = (v - KINECT_SD.cy) / KINECT_SD.fy * top
    on_top = (np.abs(x) < half_side_m) & (np.abs(y) < half_side_m)
    return np.where(on_top, top, table).astype(np.float32)


def square_footprint(workspace, half_side_m=0.15):
    uv = np.stack(np.meshgrid(np.arange(200), np.arange(200)), axis=-1).astype(float)
    xy = workspace.pixel_to_table(uv)
    return np.all(np.abs(xy) < half_side_m, axis=-1)


@pytest.mark.parametrize("sigma_mm, layer_mm", [(1.0, 4.0), (2.0, 4.0), (3.0, 5.0)])
def test_smallest_layer_resolved_at_each_noise_level(sigma_mm, layer_mm):
    """The thinnest layer masked with IoU >= 0.95 (the HeightMapper docstring's figures): a 0.3 m
    square of that thickness under sigma_mm of depth noise, with flying pixels along its edges."""
    from sim_bridge.kinect import apply_depth_noise

    workspace = WorkspaceConfig()
    extrinsics = CameraExtrinsics.from_position_quaternion([0.45, 0.0, 0.9], LOOK_DOWN_XYZW)
    depth = raised_square_depth(extrinsics, workspace, layer_mm / 1000)
    noise = DepthNoiseModel(sigma_mm=sigma_mm, flying_pixel_fraction=0.5)
    mapper = HeightMapper(KINECT_SD, extrinsics, workspace)
    truth = square_footprint(workspace)
    assert truth.sum() == 120 * 120  # 0.3 m of 2.5 mm pixels
    for seed in range(3):
        observation = mapper(apply_depth_noise(depth, noise, np.random.default_rng(seed)))
        assert mask_iou(observation.mask, truth) >= 0.95


TRUE_MAP = HeightMapConfig(median_px=1, min_threshold_m=1e-4, min_blob_px=0)  # every reading, unfiltered
LAYER_M = 0.0075  # one towel layer as the simulated Kinect sees it (the flat towel's top, checked below)


def true_height(cell) -> np.ndarray:
    """The cell's height map from its noise-free depth render, unfiltered: the truth to compare with."""
    mapper = HeightMapper.from_config(dataclasses.replace(cell.kinect_config, height_map=TRUE_MAP), cell.workspace)
    return mapper(cell.kinect.render_depth_metres()).height


def grown(mask, px):
    return cv2.dilate(mask.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)) > 0


def shrunk(mask, px):
    return cv2.erode(mask.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)) > 0


@pytest.fixture(scope="module")
def flat_cell():
    from sim_bridge.cell import SimCell, nominal_config
    from sim_bridge.oracle import sim_config_for

    cell = SimCell(nominal_config(sim_config_for(13)), seed=0)
    yield cell
    cell.close()


@pytest.fixture(scope="module")
def corner_folded_cell():
    """The nominal towel with one corner folded onto its centre (goals.yaml corner_in), and the
    towel's side before the fold."""
    from sim_bridge.cell import SimCell, nominal_config
    from sim_bridge.goals import GoalLibrary
    from sim_bridge.oracle import fold_action, sim_config_for

    cell = SimCell(nominal_config(sim_config_for(13)), seed=0)
    side_m = float(np.ptp(cell.particles()[:, 0]))
    (fold,) = GoalLibrary.load().get("corner_in").folds
    cell.execute(*fold_action(cell.sim, fold))
    yield cell, side_m
    cell.close()


@pytest.mark.parametrize("sigma_mm", [1.0, 2.0, 3.0])
def test_flat_towel_on_the_simulated_cell_survives_1_to_3_mm_of_noise(flat_cell, sigma_mm):
    truth = true_height(flat_cell)
    footprint = truth > 0.001
    # the towel covers the area its vertices span (the nominal 0.325 m towel: 130 x 130 pixels of
    # 2.5 mm), one layer thick
    area_px = ConvexHull(flat_cell.particles()[:, :2]).volume / 0.0025 ** 2  # a 2-D hull's volume is its area
    assert footprint.sum() == pytest.approx(area_px, rel=0.03)
    assert np.median(truth[footprint]) == pytest.approx(LAYER_M, abs=5e-4)
    assert flat_cell.kinect.config.noise.flying_pixel_fraction == 0.5  # camera.yaml's flying pixels are on
    flat_cell.kinect.reseed(7, sigma_mm=sigma_mm)  # camera.yaml says 1 mm: the mapper is not told
    observation = flat_cell.observe()
    assert mask_iou(observation.mask, footprint) >= 0.95
    assert not observation.mask[~grown(footprint, 2)].any()  # nothing but the towel
    # heights: the median absolute error over the true footprint (a pixel missing from the mask
    # counts with its whole 7.5 mm)
    assert np.median(np.abs(observation.height - truth)[footprint]) <= 0.002
    # the mapper found the noise itself: the raw map's per-pixel sigma is the depth's, with the
    # 1 mm rounding's 1/sqrt(12) mm added in quadrature
    expected_sigma = math.hypot(sigma_mm, 1.0 / math.sqrt(12.0)) / 1000.0
    assert flat_cell.height_mapper.last_noise_sigma_m == pytest.approx(expected_sigma, rel=0.1)
    # threshold: 5 sigmas of the filtered map's noise (0.31 of the raw's), at least 2 mm
    assert flat_cell.height_mapper.last_threshold_m == pytest.approx(max(5 * 0.31 * expected_sigma, 0.002), rel=0.1)


@pytest.mark.parametrize("sigma_mm", [1.0, 3.0])
def test_a_folded_corner_reads_as_two_layers(corner_folded_cell, sigma_mm):
    cell, side_m = corner_folded_cell
    truth = true_height(cell)
    # away from the fold's rounded edge (2 px in): one layer, and two where the corner lies on the towel
    one = shrunk((truth > 0.5 * LAYER_M) & (truth < 1.5 * LAYER_M), 2)
    two = shrunk((truth > 1.5 * LAYER_M) & (truth < 2.5 * LAYER_M), 2)
    # the folded corner is a right triangle with legs of half the side (65 px for the nominal
    # 0.325 m towel: 2112 px), less its rounded rim
    legs_px = side_m / 2 / 0.0025
    assert 0.5 * legs_px ** 2 / 2 < two.sum() < legs_px ** 2 / 2 and one.sum() > 4 * two.sum()
    cell.kinect.reseed(11, sigma_mm=sigma_mm)
    observation = cell.observe()
    layers = np.rint(observation.height / LAYER_M)
    assert np.mean(layers[one] == 1) >= 0.99 and np.mean(layers[two] == 2) >= 0.99
    # the step between them is one layer
    step = np.median(observation.height[two]) - np.median(observation.height[one])
    assert step == pytest.approx(LAYER_M, abs=1e-3)
