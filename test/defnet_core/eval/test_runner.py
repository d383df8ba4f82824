"""`defnet eval` end to end on a 9x9 towel with a tiny random-weight model folder and a user goal file."""

import json

import numpy as np
import pytest
import torch

from defnet_core import baselines
from defnet_core.bench_policy import random_models
from defnet_core.cli import main
from defnet_core.config import ConfigError
from defnet_core.eval import EvalConfig, EvalError, run_eval
from defnet_core.eval.runner import load_records, trial_seed
from defnet_core.lsr import LSRConfig, build_roadmap
from defnet_core.policy import DeFNetPolicy, PolicyConfig, PolicyModelError
from defnet_core.workspace import WorkspaceConfig
from sim_bridge.cell import SimCell
from sim_bridge.goals import GoalLibrary
from sim_bridge.oracle import execute_goal, sim_config_for

TINY = {"vae": {"image_size": 32, "latent_dim": 4, "widths": (4, 8, 8, 8), "fc_dim": 16},
        "flownet": {"widths": (2, 4, 4, 4, 4)}, "picknet": {"channels": 4}, "apm": {"latent_dim": 4, "hidden": (16,)}}

# A user's goal file: one goal the model never saw, one whose fold leaves the workspace.
GOALS = """\
format: 1
goals:
  my_corner:
    tier: 1
    description: the far corner onto the centre
    folds:
      - {pick: [1.0, 1.0], place: [0.5, 0.5]}
  off_the_table:
    tier: 1
    folds:
      - {pick: [0.0, 0.0], place: [-0.5, -0.5]}
"""


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    """A tiny model folder whose roadmap runs flat -> one corner folded in."""
    torch.set_num_threads(1)
    cell = SimCell(sim_config_for(9), seed=0)
    try:
        run = execute_goal(cell, GoalLibrary.load().get("corner_in"))
    finally:
        cell.close()
    models = random_models(TINY, seed=0)
    with torch.inference_mode():
        heights = np.stack([run.start.observation.height, run.final.observation.height])
        z = models["vae"].eval().encode(torch.from_numpy(heights))[0].double().numpy()
    roadmap = build_roadmap(z[:1], z[1:], np.ones(1, dtype=int), LSRConfig(tau=1e-9))
    policy = DeFNetPolicy(models["vae"], models["flownet"], models["picknet"], roadmap, PolicyConfig(),
                          WorkspaceConfig.load(), apm=models["apm"])
    return policy.save(tmp_path_factory.mktemp("model") / "tiny")


@pytest.fixture
def goals_file(tmp_path):
    path = tmp_path / "my_goals.yaml"
    path.write_text(GOALS)
    return path


def config(out, goals, model, **overrides):
    settings = dict(out_dir=str(out), goals_path=str(goals), methods=("defnet", "oracle", "random"), trials=2,
                    model_dir=str(model), grid=9)
    settings.update(overrides)
    return EvalConfig(**settings)


def test_eval_runs_reports_and_resumes(tmp_path, goals_file, model_dir):
    out = tmp_path / "eval"
    first = run_eval(config(out, goals_file, model_dir), progress=False)
    assert (first.ran, first.skipped, first.failed) == (12, 0, 6)
    records = load_records(out)
    assert len(records) == 12
    failed = [r for r in records if r["status"] == "failed"]
    assert {r["goal"] for r in failed} == {"off_the_table"}
    assert all(r["failure"].startswith("goal state could not be made: OutsideWorkspace") for r in failed)
    ok = [r for r in records if r["status"] == "ok"]
    assert {r["method"] for r in ok} == {"defnet", "oracle", "random"}
    assert {r["seed"] for r in ok} == {trial_seed(0, 0), trial_seed(0, 1)}
    oracle = [r for r in ok if r["method"] == "oracle"]
    # same_start: the goal is the oracle's fold of the trial's own start, so the oracle folding that
    # start again lands on it exactly (the simulation is deterministic) and sees the same image
    assert all(r["n_actions"] == 1 and r["stop_reason"] == "sequence_done" for r in oracle)
    assert [(r["error_mm"], r["iou"]) for r in oracle] == [(0.0, 1.0), (0.0, 1.0)]
    assert sorted(p.name for p in (out / "goals").glob("*.npz")) == ["my_corner__t000.npz", "my_corner__t001.npz"]
    assert all(0.0 <= r["iou"] <= 1.0 and r["error_mm"] >= 0 for r in ok)
    # the goal was never in the model's roadmap: how far its latent lies from the nearest node is on record
    assert all(r["goal_node_distance"] > 0 for r in ok if r["method"] == "defnet")
    for name in ("tables.md", "tables.csv", "episodes.csv", "figures/my_corner.png", "figures/table1.png"):
        assert (out / name).is_file(), name
    assert "### Table 1" in (out / "tables.md").read_text()
    assert len((out / "episodes.csv").read_text().splitlines()) == 13

    stamps = {p: p.stat().st_mtime_ns for p in (out / "episodes").glob("*.json")}
    again = run_eval(config(out, goals_file, model_dir), progress=False)
    assert (again.ran, again.skipped) == (0, 12)
    assert {p: p.stat().st_mtime_ns for p in (out / "episodes").glob("*.json")} == stamps

    more = run_eval(config(out, goals_file, model_dir, trials=3, figures=False), progress=False)
    assert (more.ran, more.skipped) == (6, 12)

    with pytest.raises(EvalError, match="holds a run with other settings \\(seed\\)"):
        run_eval(config(out, goals_file, model_dir, seed=1), progress=False)
    with pytest.raises(EvalError, match="holds a run with other settings \\(protocol\\)"):
        run_eval(config(out, goals_file, model_dir, protocol="fixed_goal"), progress=False)
    with pytest.raises(EvalError, match="holds a run with other settings \\(place_radius_px\\)"):
        run_eval(config(out, goals_file, model_dir, place_radius_px=0.0), progress=False)
    with pytest.raises(EvalError, match="holds a run with other settings \\(place_gain\\)"):
        run_eval(config(out, goals_file, model_dir, place_gain=1.1), progress=False)
    with pytest.raises(EvalError, match="holds a run with other settings \\(keep_plan\\)"):
        run_eval(config(out, goals_file, model_dir, keep_plan=False), progress=False)
    stored = json.loads((out / "run.json").read_text())
    assert stored["place_radius_px"] == 4.0 and stored["place_gain"] == 1.0 and stored["keep_plan"] is True and stored["goal_place"] is True


def test_fixed_goal_protocol_uses_one_goal_made_on_the_nominal_towel(tmp_path, goals_file, model_dir):
    out = tmp_path / "eval"
    run_eval(config(out, goals_file, model_dir, methods=("oracle",), protocol="fixed_goal", figures=False),
             progress=False)
    assert sorted(p.name for p in (out / "goals").glob("*.npz")) == ["my_corner.npz"]
    oracle = sorted((r for r in load_records(out) if r["status"] == "ok"), key=lambda r: r["trial"])
    # each trial's start is moved and turned from the nominal towel the goal was folded on
    assert len(oracle) == 2 and all(r["error_mm"] > 1.0 for r in oracle)
    assert (out / "tables.md").read_text().startswith("Protocol fixed_goal")
    with pytest.raises(ConfigError, match="protocol must be one of same_start, fixed_goal, got 'same'"):
        config(out, goals_file, model_dir, protocol="same")


def test_a_failing_episode_is_recorded_and_the_rest_go_on(tmp_path, goals_file, model_dir, monkeypatch):
    def broken(env, task, policy):
        raise RuntimeError("the gripper fell off")

    monkeypatch.setitem(baselines.METHODS, "random", broken)
    out = tmp_path / "eval"
    summary = run_eval(config(out, goals_file, model_dir, methods=("oracle", "random"), trials=1, figures=False),
                       progress=False)
    records = {(r["method"], r["goal"]): r for r in load_records(out)}
    assert summary.ran == 4
    assert records["random", "my_corner"]["status"] == "failed"
    assert records["random", "my_corner"]["failure"] == "RuntimeError: the gripper fell off"
    assert records["oracle", "my_corner"]["status"] == "ok"
    assert "- Random: 1 x RuntimeError: the gripper fell off" in (out / "tables.md").read_text()


def test_the_cli_runs_worker_processes(tmp_path, goals_file, capsys):
    out = tmp_path / "eval"
    rc = main(["eval", "--goals", str(goals_file), "--methods", "oracle,random", "--trials", "1", "--out", str(out),
               "--grid", "9", "--workers", "2", "--no-figures", "--towel", "0.35", "--policy", "paper",
               "--keep-plan"])
    assert rc == 0
    assert "4 episode(s) run, 0 already finished, 2 failed" in capsys.readouterr().out
    records = load_records(out)
    assert sorted((r["method"], r["goal"], r["status"]) for r in records) == [
        ("oracle", "my_corner", "ok"), ("oracle", "off_the_table", "failed"),
        ("random", "my_corner", "ok"), ("random", "off_the_table", "failed")]
    stored = json.loads((out / "run.json").read_text())
    assert stored["model"] is None  # no learned method: no model needed
    assert stored["sim"]["cloth"]["side_x_m"] == stored["sim"]["cloth"]["side_y_m"] == [0.35, 0.35]
    # the paper's settings with one flag given on top of them
    assert (stored["extra_actions"], stored["place_radius_px"], stored["goal_place"], stored["keep_plan"]) == \
        (None, 0.0, False, True)


def test_bad_requests_are_clear_errors(tmp_path, goals_file, capsys):
    with pytest.raises(ConfigError, match=r"towel must be two sides in \[0.1, 0.45\] m .*got \(0.3, 0.6\)"):
        config(tmp_path / "r", goals_file, tmp_path, towel=(0.3, 0.6))
    with pytest.raises(SystemExit):
        main(["eval", "--towel", "0.3x0.4x0.5", "--out", str(tmp_path / "t")])
    assert "--towel must be SIDE or SIDExSIDE in metres (e.g. 0.35 or 0.30x0.40), got '0.3x0.4x0.5'" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="place_radius_px must be a finite number >= 0 px, got -1.0"):
        config(tmp_path / "r", goals_file, tmp_path, place_radius_px=-1.0)
    with pytest.raises(ConfigError, match="place_gain must be a finite number > 0, got 0.0"):
        config(tmp_path / "r", goals_file, tmp_path, place_gain=0.0)
    assert main(["eval", "--methods", "defnet,dfnet", "--out", str(tmp_path / "a")]) == 2
    assert "unknown method(s) ['dfnet']; known: defnet, defnet_no_iim, ffn_no_subgoals, lsr_apm, oracle, random" \
        in capsys.readouterr().err
    with pytest.raises(PolicyModelError, match="model folder '.*missing' not found"):
        run_eval(config(tmp_path / "b", goals_file, tmp_path / "missing"), progress=False)
    assert not (tmp_path / "b").exists()  # nothing was run or written
    assert main(["eval", "--goals", str(goals_file), "--model", str(tmp_path / "missing"), "--out",
                 str(tmp_path / "c")]) == 2
    assert "model folder" in capsys.readouterr().err
