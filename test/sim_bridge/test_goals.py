import pytest
import yaml

from defnet_core.config import ConfigError
from sim_bridge.goals import Fold, GoalError, GoalLibrary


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


def test_validation_goals_are_the_evaluation_goals_mirrored():
    # they choose the policy's settings, so none may be an evaluation goal's own fold sequence
    evaluation, validation = GoalLibrary.load(), GoalLibrary.load("validation_goals.yaml")
    assert set(validation.goals) == {f"{name}_mirrored" for name in evaluation.goals}
    for name, goal in evaluation.goals.items():
        mirrored = validation.get(f"{name}_mirrored")
        assert mirrored.tier == goal.tier
        assert mirrored.folds == tuple(Fold(pick=(1.0 - f.pick[0], f.pick[1]), place=(1.0 - f.place[0], f.place[1]))
                                       for f in goal.folds)
        assert mirrored.folds != goal.folds
    assert validation.get("corner_in_mirrored").folds == (Fold(pick=(1.0, 0.0), place=(0.5, 0.5)),)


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
