from defnet_core.robot.bench import bench_robot


def test_bench_solves_every_target_and_plans_every_fold():
    figures = bench_robot(n=50, seed=3)
    assert figures["ik_targets"] == 50 and figures["ik_success_rate"] == 1.0
    assert figures["ik_worst_position_error_m"] < 1e-6
    assert figures["pick_place_plans"] == 1 and figures["pick_place_refused"] == 0
    # Robot time with the shipped speeds: at least the four 0.08-0.10 m lines at 0.15 m/s.
    assert figures["pick_place_robot_time_median_s"] > 4 * 0.08 / 0.15
