import numpy as np
import pytest
import yaml

from defnet_core.config import ConfigError
from sim_bridge.fold_geometry import ideal_mirrored_fold
from sim_bridge.goals import Fold, Goal, GoalError, GoalLibrary


def write(tmp_path, data):
    path = tmp_path / "goals.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_shipped_library_has_the_tiers():
    library = GoalLibrary.load()
    counts = {tier: len(goals) for tier, goals in library.by_tier().items()}
    assert counts[1] >= 3 and counts[2] >= 3 and counts[3] >= 3 and counts[4] >= 2
    goal = library.get("diagonal_triangle")
    assert goal.tier == 1 and goal.folds == (Fold(pick=(0.0, 0.0), place=(1.0, 1.0)),)
    for goal in library.goals.values():
        assert len(goal.folds) == goal.tier


def ideal_result(goal, n: int = 41) -> np.ndarray:
    """(n * n, 3) material points of a unit towel after the goal's folds, each the ideal mirrored fold
    of its pick onto its place (fold_geometry), in the flat towel's (s, t) coordinates."""
    s, t = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    material = np.stack([s.ravel(), t.ravel()], axis=1)
    points = np.column_stack([material, np.zeros(len(material))])
    for fold in goal.folds:
        pick = points[np.argmin(np.linalg.norm(material - fold.pick, axis=1)), :2]
        points = ideal_mirrored_fold(points, pick, np.asarray(fold.place), layer_height=0.03)
    return points


def footprint(points, cell: float = 0.05) -> set:
    return set(map(tuple, np.floor(points[:, :2] / cell).astype(int).tolist()))


def test_no_validation_goal_folds_an_evaluation_goals_state_or_image():
    # the validation goals choose the policy's settings, so none may put the towel where an evaluation
    # goal does: the same corners in another order, or the double triangle mirrored (s -> 1 - s), its
    # own two folds reversed, which lays every point where the double triangle does in other layers
    evaluation, validation = GoalLibrary.load(), GoalLibrary.load("validation_goals.yaml")
    assert sorted(g.tier for g in validation.goals.values()) == sorted(g.tier for g in evaluation.goals.values())
    results = {name: ideal_result(goal) for name, goal in evaluation.goals.items()}
    areas = {name: footprint(points) for name, points in results.items()}
    for name, goal in validation.goals.items():
        assert len(goal.folds) == goal.tier
        points = ideal_result(goal)
        area = footprint(points)
        for other, other_points in results.items():
            distance = np.linalg.norm(points[:, :2] - other_points[:, :2], axis=1).mean()
            iou = len(area & areas[other]) / len(area | areas[other])
            assert distance > 0.01 and iou < 0.95, f"{name} folds {other} again: {distance:.3f} apart, IoU {iou:.2f}"


def test_the_ideal_result_catches_a_reordered_goal_and_a_reversed_stack():
    library = GoalLibrary.load()
    reordered = Goal("reordered", 4, tuple(reversed(library.get("all_corners_in").folds)))
    np.testing.assert_allclose(ideal_result(reordered)[:, :2], ideal_result(library.get("all_corners_in"))[:, :2])
    double = library.get("double_triangle")
    reversed_stack = Goal("reversed", 2, tuple(Fold(pick=(1 - f.pick[0], f.pick[1]), place=(1 - f.place[0], f.place[1]))
                                               for f in double.folds))
    # every point lands where it does in the double triangle; only the order of the layers differs,
    # which the height map does not show (in the simulator the two goal states lie 31 mm apart)
    reversed_points, double_points = ideal_result(reversed_stack), ideal_result(double)
    np.testing.assert_allclose(reversed_points[:, :2], double_points[:, :2], atol=1e-9)
    assert not np.allclose(reversed_points[:, 2], double_points[:, 2])


def test_user_file_loads(tmp_path):
    path = write(tmp_path, {"format": 1, "goals": {"my_fold": {"tier": 1, "folds": [{"pick": [1, 1], "place": [0.5, 0.5]}]}}})
    assert GoalLibrary.load(path).get("my_fold").folds[0].pick == (1.0, 1.0)


@pytest.mark.parametrize("goal, message", [
    ({"tier": 2, "folds": [{"pick": [0, 0], "place": [1, 1]}]}, "goal 'g': tier 2 needs 2 fold"),
    ({"tier": 1, "folds": [{"pick": [0, 0], "plac": [1, 1]}]}, r"goal 'g': folds\[0\]: expected"),
    ({"tier": 1, "folds": [{"pick": [1.2, 0], "place": [1, 1]}]}, r"folds\[0\]: pick \[1.2, 0\] must lie within"),
    ({"tier": 1, "folds": [{"pick": [0, 0], "place": [".5", 1]}]}, "place must be two numbers"),
    ({"tier": 1, "folds": [{"pick": [0, 0], "place": [1, 1]}], "colour": "red"}, r"unknown field\(s\) \['colour'\]"),
    ({"tier": 0, "folds": []}, "tier must be a positive integer, got 0"),
])
def test_malformed_goal_names_goal_and_field(tmp_path, goal, message):
    path = write(tmp_path, {"format": 1, "goals": {"g": goal}})
    with pytest.raises(GoalError, match=message):
        GoalLibrary.load(path)


def test_malformed_file(tmp_path):
    with pytest.raises(GoalError, match="format must be 1"):
        GoalLibrary.load(write(tmp_path, {"goals": {}}))
    path = tmp_path / "broken.yaml"
    path.write_text("goals: [unclosed")
    with pytest.raises(ConfigError, match="broken.yaml: not valid YAML"):
        GoalLibrary.load(path)


def test_unknown_goal_name_lists_the_known_ones():
    with pytest.raises(GoalError, match="unknown goal 'corner_inn'.*corner_in"):
        GoalLibrary.load().get("corner_inn")
