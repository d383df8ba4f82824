"""defnet bench graph's arithmetic: the shares of the steps' wall time (the run itself is the demo's,
test_demo.py)."""

import pytest

from defnet_ros.bench_graph import step_shares


def test_step_shares_split_the_steps_wall_time_by_hand():
    steps = [{"step_s": 10.0, "motion_s": 8.0, "observation_s": 1.0, "planning_s": 0.5},
             {"step_s": 6.0, "motion_s": 4.0, "observation_s": 1.0, "planning_s": 0.5}]
    shares = step_shares(steps)
    assert shares["steps_wall_s"] == 16.0
    assert shares["motion_share"] == pytest.approx(12 / 16)
    assert shares["fresh_frame_share"] == pytest.approx(2 / 16)
    # planning + messaging is the rest: the planner's 1 s and the coordinator's own 1 s
    assert shares["planning_messaging_share"] == pytest.approx(2 / 16)
