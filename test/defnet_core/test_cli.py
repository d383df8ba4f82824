"""The `defnet` command line: verbs run, print what they say, and fail with a clear message."""

import json
import subprocess
import sys

from defnet_core.cli import main as defnet


def test_help_lists_the_verbs():
    out = subprocess.run([sys.executable, "-m", "defnet_core.cli", "--help"], capture_output=True, text=True, check=True).stdout
    for verb in ("goals", "sim-fold", "generate", "bench", "demo"):
        assert verb in out


def test_goals_lists_every_tier(capsys):
    assert defnet(["goals"]) == 0
    out = capsys.readouterr().out
    assert all(f"tier {tier}:" in out for tier in (1, 2, 3, 4)) and "diagonal_triangle" in out


def test_bad_goal_file_is_an_error_naming_it(tmp_path, capsys):
    path = tmp_path / "goals.yaml"
    path.write_text("format: 1\ngoals: {g: {tier: 1, folds: []}}\n")
    assert defnet(["goals", "--goals", str(path)]) == 2
    assert f"{path}: goal 'g': folds must be a non-empty list" in capsys.readouterr().err


def test_bench_robot_json(capsys):
    assert defnet(["bench", "robot", "--json", "--targets", "60"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["ik_targets"] == 60 and figures["ik_success_rate"] == 1.0


def test_bench_sim_json_on_a_small_towel(capsys):
    assert defnet(["bench", "sim", "--json", "--grid", "9", "--actions", "2"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["grid"] == 9 and figures["n_actions"] == 2
    for key in ("seconds_per_action_median", "sim_seconds_per_action", "realtime_factor", "pass_through_fraction",
                "depth_render_ms_median", "height_map_ms_median"):
        assert figures[key] >= 0, key
