import dataclasses

import numpy as np
import pytest

from defnet_core.config import ConfigError, from_dict
from defnet_core.workspace import WorkspaceConfig
from sim_bridge.cloth import (ClothConfig, ClothSim, OutsideWorkspace, PickOutsideCloth, SimConfig, SimInputError,
                              SimulationUnstable)
from sim_bridge.fold_geometry import ideal_mirrored_fold, pass_through_fraction

WORKSPACE = WorkspaceConfig(table_origin_in_base=(0.45, 0.05, 0.02), table_yaw_in_base=0.3)


def small_config(**cloth) -> SimConfig:
    """A 10 x 10 towel (fast); ``cloth`` overrides ClothConfig fields."""
    base = SimConfig.load()
    fields = {"vertices_x": 10, "vertices_y": 10, **cloth}
    return dataclasses.replace(base, cloth=dataclasses.replace(base.cloth, **fields))


def fixed_config(**cloth) -> SimConfig:
    """A small 0.30 m towel with no randomisation: centred and square to the table."""
    fields = {"side_x_m": 0.30, "side_y_m": 0.30, **cloth}
    return small_config(start_offset_m=0.0, start_yaw_rad=0.0, mass_kg=(0.1, 0.1), friction=(1.0, 1.0),
                        edge_damping=(0.001, 0.001), **fields)


@pytest.fixture(scope="module")
def sim():
    return ClothSim(small_config(), WORKSPACE)


# --- config ---------------------------------------------------------------------------------------
def test_shipped_config_loads_and_rejects_unknown_and_bad_fields(tmp_path):
    config = SimConfig.load()
    assert config.cloth.grid_shape == (25, 25)
    # the training ranges: sides 0.25-0.40 m within 1.5:1, yaw +-0.3 rad, depth noise 1-3 mm
    assert config.cloth.side_x_m == config.cloth.side_y_m == (0.25, 0.40) and config.cloth.max_aspect_ratio == 1.5
    assert config.cloth.start_yaw_rad == 0.3 and config.sensor.depth_sigma_mm == (1.0, 3.0)
    # the evaluation's trials: the paper's 0.30 m square, the training data's yaw range
    assert (config.trials.side_x_m, config.trials.side_y_m, config.trials.start_yaw_rad) == (0.30, 0.30, None)
    path = tmp_path / "sim.yaml"
    path.write_text("cloth:\n  vertices_x: 10\n  stifness: 3\n")
    with pytest.raises(ConfigError, match="stifness"):
        SimConfig.load(path)
    with pytest.raises(ConfigError, match=r"friction.*\(1\.0, 0\.5\)"):
        from_dict(SimConfig, {"cloth": {"friction": [1.0, 0.5]}})
    with pytest.raises(ConfigError, match="vertices_y.*2"):
        ClothConfig(vertices_y=2)
    with pytest.raises(ConfigError, match="timestep_s"):
        from_dict(SimConfig, {"physics": {"timestep_s": float("nan")}})
    # a side given as one number is fixed; a pair no towel within the aspect ratio fits is refused
    path.write_text("cloth:\n  side_x_m: 0.35\n  side_y_m: [0.30, 0.40]\n")
    assert SimConfig.load(path).cloth.side_x_m == (0.35, 0.35) and SimConfig.load(path).cloth.side_y_m == (0.30, 0.40)
    with pytest.raises(ConfigError, match=r"side_x_m \(0\.3, 0\.3\) and side_y_m \(0\.5, 0\.5\).*max_aspect_ratio 1\.5"):
        from_dict(SimConfig, {"cloth": {"side_x_m": 0.30, "side_y_m": 0.50}})
    with pytest.raises(ConfigError, match=r"side_y_m must be a range.*\(0\.4, 0\.3\)"):
        from_dict(SimConfig, {"cloth": {"side_y_m": [0.40, 0.30]}})
    with pytest.raises(ConfigError, match="sensor.*depth_sigma_mm"):
        from_dict(SimConfig, {"sensor": {"depth_sigma_mm": [3.0, 1.0]}})
    with pytest.raises(ConfigError, match="side_x_m must be a number in \\[0.02, 2.0\\], got 'big'"):
        from_dict(SimConfig, {"trials": {"side_x_m": "big"}})


# --- the towel --------------------------------------------------------------------------------------
def test_flat_start_pose_lies_where_start_pose_xy_says(sim):
    sim.reset(3)
    particles = sim.particles_table()
    assert particles.shape == (100, 3) and sim.grid_shape == (10, 10)
    # flat on the table: centres one particle radius above the surface (z = 0 of the table frame)
    np.testing.assert_allclose(particles[:, 2], sim.config.cloth.particle_radius_m, atol=5e-4)
    np.testing.assert_allclose(particles[:, :2], sim.start_pose_xy(sim.material_coords()), atol=1e-3)
    # base_link and table frame agree through the workspace transform
    np.testing.assert_allclose(WORKSPACE.table_to_base(particles), sim.particles(), atol=1e-12)


def test_material_coords_and_start_pose_of_a_fixed_rectangle():
    sim = ClothSim(fixed_config(side_x_m=0.30, side_y_m=0.20, vertices_x=7, vertices_y=5), WORKSPACE)
    st = sim.material_coords()
    assert st.shape == (35, 2) and sim.grid_shape == (7, 5)
    # vertex index = i_s * vertices_t + i_t
    np.testing.assert_allclose(st[0], [0, 0])
    np.testing.assert_allclose(st[4], [0, 1])
    np.testing.assert_allclose(st[34], [1, 1])
    # centred, unrotated: s = 0..1 spans x = -0.15..0.15, t = 0..1 spans y = -0.10..0.10
    np.testing.assert_allclose(sim.start_pose_xy([[0.0, 0.0], [1.0, 0.5]]), [[-0.15, -0.10], [0.15, 0.0]])
    particles = sim.particles_table()
    np.testing.assert_allclose(np.ptp(particles[:, :2], axis=0), [0.30, 0.20], atol=1e-3)


def test_a_rectangular_towel_folds_a_corner_onto_its_centre():
    sim = ClothSim(fixed_config(side_x_m=0.30, side_y_m=0.20, vertices_x=16, vertices_y=11), WORKSPACE)
    flat = sim.particles_table()
    pick, place = sim.start_pose_xy((0.0, 0.0)), sim.start_pose_xy((0.5, 0.5))
    np.testing.assert_allclose(place, [0.0, 0.0], atol=1e-12)
    sim.pick_and_place(pick, place)
    after = sim.particles_table()
    layer = sim.config.cloth.layer_height_m
    np.testing.assert_allclose(after[0, :2], place, atol=0.01)
    assert pass_through_fraction(flat, after, layer) == 0.0
    assert np.linalg.norm(after - ideal_mirrored_fold(flat, pick, place, layer), axis=1).mean() < 0.01


def test_same_seed_gives_identical_particles_and_other_seeds_differ():
    first = ClothSim(small_config(), WORKSPACE, seed=7)
    start = first.particles()
    pick, place = first.start_pose_xy((0.0, 0.0)), first.start_pose_xy((0.5, 0.5))
    material = (first.mass_kg, first.friction, first.edge_damping)
    first.pick_and_place(pick, place)
    folded = first.particles()
    first.reset(8)
    assert not np.array_equal(first.particles(), start)
    assert (first.mass_kg, first.friction, first.edge_damping) != material
    # a second simulator, and the first one after another episode, replay seed 7 bit for bit
    second = ClothSim(small_config(), WORKSPACE, seed=7)
    first.reset(7)
    np.testing.assert_array_equal(first.particles(), start)
    np.testing.assert_array_equal(second.particles(), start)
    second.pick_and_place(pick, place)
    np.testing.assert_array_equal(second.particles(), folded)


def test_ranges_of_width_zero_are_no_randomisation():
    sim = ClothSim(fixed_config(), WORKSPACE, seed=1)
    one = sim.particles()
    sim.reset(2)
    np.testing.assert_array_equal(sim.particles(), one)
    assert sim.mass_kg == 0.1 and sim.friction == 1.0 and sim.start_yaw == 0.0


def test_randomised_start_stays_within_its_ranges(sim):
    cloth = sim.config.cloth
    for seed in range(5):
        sim.reset(seed)
        assert np.all(np.abs(sim.start_offset_xy) <= cloth.start_offset_m)
        assert abs(sim.start_yaw) <= cloth.start_yaw_rad
        assert cloth.friction[0] <= sim.friction <= cloth.friction[1]
        assert cloth.mass_kg[0] <= sim.mass_kg <= cloth.mass_kg[1]
        np.testing.assert_allclose(sim.model.body_mass[sim.model.flex_vertbodyid].sum(), sim.mass_kg)


# --- towel sizes drawn per reset ------------------------------------------------------------------
def sized_config(**cloth) -> SimConfig:
    """A 6 x 6 towel (cheap to rebuild) with the shipped size ranges unless ``cloth`` says otherwise."""
    return small_config(vertices_x=6, vertices_y=6, **cloth)


def test_drawn_sides_lie_in_their_ranges_within_the_aspect_ratio():
    cloth = SimConfig.load().cloth
    sides = np.array([cloth.draw_sides(np.random.default_rng(seed)) for seed in range(2000)])
    assert sides.min() >= 0.25 and sides.max() <= 0.40
    assert (sides.max(axis=1) / sides.min(axis=1)).max() <= 1.5
    # the whole range is drawn: both ends come within 5 mm, and rectangles near 1.5:1 occur
    assert sides.min(axis=0).max() < 0.255 and sides.max(axis=0).min() > 0.395
    assert (sides.max(axis=1) / sides.min(axis=1)).max() > 1.45
    # ranges of width 0 give their value exactly; a 0.30 x 0.40 towel is within 1.5:1
    fixed = dataclasses.replace(cloth, side_x_m=(0.30, 0.30), side_y_m=(0.40, 0.40))
    assert fixed.draw_sides(np.random.default_rng(1)) == (0.30, 0.40) and fixed.fixed_size
    # 0.2-0.3 x 0.5-0.6 at 2.5:1 at most: side_x is drawn from 0.2-0.3, side_y from x's admissible part
    narrow = dataclasses.replace(cloth, side_x_m=(0.2, 0.3), side_y_m=(0.5, 0.6), max_aspect_ratio=2.5)
    for seed in range(200):
        x, y = narrow.draw_sides(np.random.default_rng(seed))
        assert 0.2 <= x <= 0.3 and 0.5 <= y <= 0.6 and y / x <= 2.5 + 1e-12
    assert narrow.nominal_sides() == pytest.approx((0.25, 0.55))


def test_a_reset_of_another_size_rebuilds_and_the_same_seed_gives_identical_particles():
    sim = ClothSim(sized_config(), WORKSPACE, seed=3)
    assert sim.builds == 1
    first_sides, first = sim.side_m, sim.particles()
    sim.reset(4)
    assert sim.side_m != first_sides and sim.builds == 2          # another size: a new scene
    model = sim.model
    sim.reset(4)
    assert sim.builds == 2 and sim.model is model                 # the same size: the same scene
    sim.reset(3)                                                  # back to seed 3's size: rebuilt
    assert sim.builds == 3 and sim.side_m == first_sides
    np.testing.assert_array_equal(sim.particles(), first)
    np.testing.assert_array_equal(ClothSim(sized_config(), WORKSPACE, seed=3).particles(), first)


def test_a_fixed_size_never_rebuilds():
    sim = ClothSim(sized_config(side_x_m=0.30, side_y_m=0.40), WORKSPACE, seed=0)
    model = sim.model
    for seed in range(1, 6):
        sim.reset(seed)
        assert sim.model is model and sim.side_m == (0.30, 0.40)
    assert sim.builds == 1


@pytest.mark.parametrize("seed", [0, 5])
def test_a_flat_towel_of_a_drawn_size_covers_side_x_times_side_y(seed):
    sim = ClothSim(small_config(), WORKSPACE, seed=seed)
    side_x, side_y = sim.side_m
    assert 0.25 <= side_x <= 0.40 and 0.25 <= side_y <= 0.40 and max(sim.side_m) / min(sim.side_m) <= 1.5
    # the particles in the towel's own frame (undo the start offset and yaw): a side_x x side_y grid
    xy = sim.particles_table()[:, :2] - sim.start_offset_xy
    c, s = np.cos(sim.start_yaw), np.sin(sim.start_yaw)
    local = xy @ np.array([[c, -s], [s, c]])
    np.testing.assert_allclose(np.ptp(local, axis=0), [side_x, side_y], atol=2e-3)
    # the grid's area (shoelace over its outline) is side_x * side_y
    nx, ny = sim.grid_shape
    index = np.arange(nx * ny).reshape(nx, ny)
    outline = np.concatenate([index[:, 0], index[-1, 1:], index[-2::-1, -1], index[0, -2:0:-1]])
    x, y = xy[outline].T
    area = 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))
    assert area == pytest.approx(side_x * side_y, rel=0.01)
    # start_pose_xy and the material coordinates follow the drawn size
    np.testing.assert_allclose(sim.particles_table()[:, :2], sim.start_pose_xy(sim.material_coords()), atol=1e-3)
    corner = sim.start_pose_xy((1.0, 1.0)) - sim.start_pose_xy((0.0, 0.0))
    assert np.linalg.norm(corner) == pytest.approx(np.hypot(side_x, side_y))


# --- folding --------------------------------------------------------------------------------------
@pytest.mark.parametrize("place_st", [(0.5, 0.5), (1.0, 1.0)], ids=["corner_in", "diagonal"])
def test_a_fold_lays_the_flap_on_top_of_the_lower_layer(place_st):
    # 16 x 16: on coarser grids a few vertices at the ends of a diagonal crease sink into the lower
    # layer (triangles that share a vertex do not collide with each other)
    # a square (a rectangle's corner folded onto the opposite one overhangs the lower layer)
    sim = ClothSim(small_config(vertices_x=16, vertices_y=16, side_x_m=0.30, side_y_m=0.30), WORKSPACE, seed=4)
    layer = sim.config.cloth.layer_height_m
    flat = sim.particles_table()
    pick, place = sim.start_pose_xy((0.0, 0.0)), sim.start_pose_xy(place_st)
    result = sim.pick_and_place(pick, place)
    after = sim.particles_table()
    assert result.grasped_vertex == 0             # the (0, 0) corner
    assert result.settled and result.steps > 0
    assert result.sim_seconds == pytest.approx(result.steps * sim.timestep)
    np.testing.assert_allclose(after[0, :2], place, atol=0.01)
    ideal = ideal_mirrored_fold(flat, pick, place, layer)
    flap = np.linalg.norm(ideal - flat, axis=1) > 0.03
    # what was folded over lies on top of what stayed: about one layer above the table layer
    assert np.all(after[flap, 2] > sim.config.cloth.particle_radius_m + 0.7 * layer)
    assert pass_through_fraction(flat, after, layer) == 0.0
    assert np.linalg.norm(after - ideal, axis=1).mean() < 0.01
    assert result.max_displacement_m == pytest.approx(np.linalg.norm(after - flat, axis=1).max())


def test_streaming_gripper_grasps_carries_and_releases():
    sim = ClothSim(fixed_config(), WORKSPACE)
    radius = sim.config.cloth.particle_radius_m
    corner = sim.particles()[99]                  # the (1, 1) corner, in base_link
    sim.set_gripper_pose(corner + [0.0, 0.0, 0.005])
    assert sim.close_gripper() == 99 and sim.grasped_vertex == 99
    for i in range(1, 26):                        # 5 cm up in 0.2 s
        sim.set_gripper_pose(corner + [0.0, 0.0, 0.005 + 0.002 * i])
        sim.step()
    sim.advance(0.2)
    held = sim.particles()[99]
    np.testing.assert_allclose(held, sim.gripper_pose(), atol=0.003)
    assert WORKSPACE.base_to_table(held)[2] > 0.045
    sim.open_gripper()
    assert sim.grasped_vertex is None
    sim.advance(0.5)
    assert WORKSPACE.base_to_table(sim.particles()[99])[2] == pytest.approx(radius, abs=1e-3)
    assert sim.sim_time > 0.9


def test_closing_out_of_reach_grasps_nothing():
    sim = ClothSim(fixed_config(), WORKSPACE)
    before = sim.particles()
    sim.set_gripper_pose(WORKSPACE.table_to_base([0.0, 0.0, 0.1]))   # 10 cm above the towel
    assert sim.close_gripper() is None and sim.grasped_vertex is None
    sim.set_gripper_pose(WORKSPACE.table_to_base([0.0, 0.0, 0.2]))
    sim.advance(0.1)
    np.testing.assert_allclose(sim.particles(), before, atol=1e-3)


# --- bad input ------------------------------------------------------------------------------------
def test_bad_picks_and_poses_raise_errors_naming_the_value(sim):
    sim.reset(0)
    with pytest.raises(PickOutsideCloth, match=r"0\.22"):
        sim.pick_and_place((0.22, 0.0), (0.0, 0.0))       # on the table, beyond the towel's edge
    with pytest.raises(OutsideWorkspace, match=r"place_xy \[0\.0, 0\.4\]"):
        sim.pick_and_place((0.0, 0.0), (0.0, 0.4))       # ROI is |x|, |y| <= 0.25
    with pytest.raises(SimInputError, match="nan"):
        sim.pick_and_place((float("nan"), 0.0), (0.0, 0.0))
    with pytest.raises(SimInputError, match="gripper TCP position.*nan"):
        sim.set_gripper_pose([0.4, np.nan, 0.1])
    with pytest.raises(SimInputError, match="speed"):
        sim.pick_and_place((0.1, 0.1), (0.0, 0.0), speed=-1.0)
    with pytest.raises(SimInputError, match="seed"):
        sim.reset(-1)
    assert issubclass(PickOutsideCloth, ValueError) and issubclass(OutsideWorkspace, ValueError)


def test_exploding_velocity_raises_simulation_unstable(sim, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo logs its instability warning to ./MUJOCO_LOG.TXT
    sim.reset(0)
    sim.data.qvel[:3] = [500.0, 0.0, 0.0]
    with pytest.raises(SimulationUnstable, match=r"sim time .* max vertex speed"):
        sim.step(1)
    sim.reset(0)
    sim.data.qpos[5] = np.nan
    with pytest.raises(SimulationUnstable, match="sim time"):
        sim.step(3)
    sim.reset(0)                                          # a reset recovers
    sim.step(2)


def test_camera_is_added_at_the_given_pose():
    pose = (WORKSPACE.table_to_base([0.0, 0.0, 0.9]), (1.0, 0.0, 0.0, 0.0))
    sim = ClothSim(small_config(vertices_x=4, vertices_y=4), WORKSPACE, camera=pose, camera_fovy_deg=53.8)
    camera = sim.model.camera(ClothSim.CAMERA_NAME)
    np.testing.assert_allclose(sim.data.cam_xpos[camera.id], pose[0])
    assert sim.model.cam_fovy[camera.id] == pytest.approx(53.8)
    with pytest.raises(SimInputError, match="quat"):
        ClothSim(small_config(vertices_x=4, vertices_y=4), WORKSPACE, camera=(pose[0], (0, 0, 0, 0)))


def test_bench_reports_its_figures_on_a_small_grid():
    from sim_bridge.bench import bench_sim

    figures = bench_sim(grid=8, n_actions=2, seed=0, workspace=WORKSPACE)
    assert figures["grid"] == 8 and figures["n_actions"] == 2
    assert figures["steps_per_action"] * figures["timestep_s"] == pytest.approx(figures["sim_seconds_per_action"])
    assert 0.0 <= figures["pass_through_fraction"] <= 1.0
    assert figures["corner_fold_error_mm"] >= 0.0 and figures["diagonal_fold_error_mm"] >= 0.0
    assert figures["seconds_per_action_median"] > 0.0 and figures["realtime_factor"] > 0.0
    with pytest.raises(ValueError, match="grid"):
        bench_sim(grid=2)
