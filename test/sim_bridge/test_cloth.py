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
    """A small towel with no randomisation: centred and square to the table."""
    return small_config(start_offset_m=0.0, start_yaw_rad=0.0, mass_kg=(0.1, 0.1), friction=(1.0, 1.0),
                        edge_damping=(0.001, 0.001), **cloth)


@pytest.fixture(scope="module")
def sim():
    return ClothSim(small_config(), WORKSPACE)


# --- config ---------------------------------------------------------------------------------------
def test_shipped_config_loads_and_rejects_unknown_and_bad_fields(tmp_path):
    config = SimConfig.load()
    assert config.cloth.grid_shape == (25, 25) and config.cloth.side_x_m == pytest.approx(0.30)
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


# --- folding --------------------------------------------------------------------------------------
@pytest.mark.parametrize("place_st", [(0.5, 0.5), (1.0, 1.0)], ids=["corner_in", "diagonal"])
def test_a_fold_lays_the_flap_on_top_of_the_lower_layer(place_st):
    # 16 x 16: on coarser grids a few vertices at the ends of a diagonal crease sink into the lower
    # layer (triangles that share a vertex do not collide with each other)
    sim = ClothSim(small_config(vertices_x=16, vertices_y=16), WORKSPACE, seed=4)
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
