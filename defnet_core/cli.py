"""The `defnet` command line. Each verb is a thin wrapper over a library function.

Heavy imports happen inside the verbs so that `defnet --help` is instant.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from defnet_core.config import ConfigError


def _goals(args) -> int:
    from sim_bridge.goals import GoalLibrary

    library = GoalLibrary.load(args.goals)
    width = max(len(name) for name in library.goals)
    for tier, goals in library.by_tier().items():
        print(f"tier {tier}:")
        for goal in goals:  # the family: sim_bridge/goals.py's goal_family of the goal's folds
            print(f"  {goal.name:{width}s}  {goal.family:14s}  {goal.description}")
    return 0


def _sim_fold(args) -> int:
    from sim_bridge.oracle import run_oracle_fold

    report = run_oracle_fold(args.goal, goals_path=args.goals, out_dir=Path(args.out), seed=args.seed,
                             grid=args.grid)
    print(report.summary())
    return 0


def _bench(args) -> int:
    if args.what == "sim":
        from sim_bridge.bench import bench_observation, bench_sim

        figures = bench_sim(grid=args.grid, n_actions=args.actions, seed=args.seed)
        figures.update(bench_observation(grid=args.grid, seed=args.seed))
    elif args.what == "robot":
        from defnet_core.robot.bench import bench_robot

        figures = bench_robot(n=args.targets, seed=args.seed)
    elif args.what == "policy":
        from defnet_core.bench_policy import bench_policy

        figures = bench_policy(nodes=args.nodes, repeats=args.repeats, seed=args.seed)
    elif args.what == "graph":
        argv = [f"--seed={args.seed}", f"--grid={args.grid}"] + ([f"--model={args.model}"] if args.model else [])
        return _ros_module("defnet_ros.bench_graph", argv + (["--json"] if args.json else []))
    else:  # argparse restricts the choices
        raise AssertionError(args.what)
    if args.json:
        print(json.dumps(figures))
    else:
        for key, value in figures.items():
            print(f"{key:32s} {value}")
    return 0


def _policy_flags(args) -> dict:
    """The policy settings (the eval's POLICY_FIELDS) the verb has flags for and the command line gave;
    the ones left out keep the ``--policy`` preset's (PolicyConfig's defaults, or the paper's)."""
    from defnet_core.eval.runner import POLICY_FIELDS
    from defnet_core.policy import PolicyConfig

    given = {name: getattr(args, name) for name in POLICY_FIELDS if getattr(args, name, None) is not None}
    if getattr(args, "policy", "default") == "paper":
        paper = PolicyConfig.paper()
        given = {**{name: getattr(paper, name) for name in POLICY_FIELDS}, **given}
    return given


def _towel_sides(text: str) -> tuple[float, float]:
    """'0.35' -> (0.35, 0.35); '0.30x0.40' -> (0.30, 0.40) (side along table +x, then +y)."""
    try:
        sides = tuple(float(part) for part in text.lower().split("x"))
    except ValueError:
        sides = ()
    if len(sides) not in (1, 2):
        raise argparse.ArgumentTypeError(f"--towel must be SIDE or SIDExSIDE in metres (e.g. 0.35 or 0.30x0.40), "
                                         f"got {text!r}")
    return sides * 2 if len(sides) == 1 else sides


def _eval(args) -> int:
    import logging

    from defnet_core.config import default_model_dir
    from defnet_core.eval import EvalConfig, run_eval
    from defnet_core.lsr import RoadmapFileError
    from defnet_core.models.checkpoint import CheckpointError
    from defnet_core.policy import PolicyModelError

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    methods = {} if args.methods is None else {"methods": tuple(m.strip() for m in args.methods.split(",") if m.strip())}
    config = EvalConfig(out_dir=args.out, goals_path=args.goals, protocol=args.protocol, trials=args.trials,
                        model_dir=args.model or str(default_model_dir()),
                        workers=args.workers, grid=args.grid, towel=args.towel, seed=args.seed,
                        max_steps=args.max_steps,
                        figures=not args.no_figures, **methods,
                        **_policy_flags(args))
    try:
        summary = run_eval(config)
    except (PolicyModelError, CheckpointError, RoadmapFileError) as exc:  # the model folder is unusable
        print(f"defnet eval: error: {exc}", file=sys.stderr)
        return 2
    print(f"{summary.ran} episode(s) run, {summary.skipped} already finished, {summary.failed} failed; "
          f"tables in {Path(args.out) / 'tables.md'}")
    return 0


def _generate(args) -> int:
    import dataclasses
    import logging

    from defnet_core.config import load_config
    from defnet_core.data.generate import GenerationConfig, generate

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    config = load_config(GenerationConfig, args.config) if args.config else GenerationConfig()
    overrides = {key: value for key, value in (("episodes_per_shard", args.episodes_per_shard), ("grid", args.grid))
                 if value is not None}
    config = dataclasses.replace(config, **overrides)
    paths = generate(args.out, args.shards, config, seed=args.seed, workers=args.workers, ray_address=args.ray)
    print(f"{len(paths)} complete shard(s) in {args.out}")
    return 0


def _ros_module(module: str, argv: list[str]) -> int:
    """Run a defnet_ros module's main in a process of its own: the verbs that drive the ROS graph
    (demo, goal, bench graph) live in defnet_ros, and defnet_core never imports rclpy."""
    import subprocess

    return subprocess.call([sys.executable, "-m", module, *argv])


# --- training (defnet_core/train) -------------------------------------------------------------------
def _training_errors() -> tuple:
    """The errors of bad input to training: reported as one line, not a traceback."""
    from defnet_core.data.shards import ShardError
    from defnet_core.lsr import RoadmapFileError
    from defnet_core.models import NonFiniteLossError
    from defnet_core.models.checkpoint import CheckpointError
    from defnet_core.train import TrainingError

    return TrainingError, CheckpointError, NonFiniteLossError, ShardError, RoadmapFileError


def _command_line(words: list, args, flags: tuple) -> str:
    """The command as a user would retype it, recorded in model.yaml."""
    import shlex

    for flag in flags:
        value = getattr(args, flag.lstrip("-").replace("-", "_"))
        if value is True:
            words.append(flag)
        elif value not in (None, False):
            words += [flag, str(value)]
    return shlex.join(["defnet", *words])


_TRAIN_FLAGS = ("--config", "--epochs", "--batch-size", "--lr", "--device", "--workers", "--seed", "--val-fraction",
                "--resume")


def _train(args) -> int:
    import os

    from defnet_core.train import train_all, train_part

    command = _command_line(["train", args.part, "--data", args.data, "--out", args.out], args, _TRAIN_FLAGS)
    overrides = {"epochs": args.epochs, "batch_size": args.batch_size, "lr": args.lr, "device": args.device,
                 "workers": args.workers, "seed": args.seed}
    common = dict(config_file=args.config, overrides=overrides, val_fraction=args.val_fraction, resume=args.resume,
                  command=command)
    try:
        if args.part == "all":
            records = train_all(args.data, args.out, **common)
        else:
            records = {args.part: train_part(args.part, args.data, args.out, **common)}
    except _training_errors() as exc:
        print(f"defnet train {args.part}: error: {exc}", file=sys.stderr)
        return 2
    if os.environ.get("RANK", "0") != "0":  # under torchrun rank 0 reports
        return 0
    for name, record in records.items():
        figures = record["validation"] if "validation" in record else {
            key: record[key] for key in ("nodes", "edges", "components", "tau")}
        print(f"{name:8s} -> {Path(args.out) / record['file']}: {json.dumps(figures)}")
    return 0


def _build_lsr(args) -> int:
    from defnet_core.train import build_lsr_from_config

    command = _command_line(["build-lsr", "--data", args.data, "--model", args.model], args,
                            ("--config", "--batch-size", "--device"))
    try:
        record = build_lsr_from_config(args.data, args.model, args.config,
                                       {"batch_size": args.batch_size, "device": args.device}, command=command)
    except _training_errors() as exc:
        print(f"defnet build-lsr: error: {exc}", file=sys.stderr)
        return 2
    print(f"{Path(args.model) / record['file']}: {record['nodes']} nodes, {record['edges']} edges, "
          f"{record['components']} components, tau {record['tau']:.4g}")
    return 0


def _quality(args) -> int:
    from defnet_core.train.quality import held_out_quality

    try:
        figures = held_out_quality(args.model, args.data, batch_size=args.batch_size, device=args.device,
                                   **_policy_flags(args))
    except _training_errors() as exc:
        print(f"defnet quality: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(figures) if args.json else "\n".join(f"{key:28s} {value}" for key, value in figures.items()))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="defnet", description="DeFNet towel folding: data, training, evaluation, simulation.")
    verbs = parser.add_subparsers(dest="verb", required=True)

    goals = verbs.add_parser("goals", help="list the goal library")
    goals.add_argument("--goals", default="goals.yaml", help="goal file (default: the shipped config/goals.yaml)")
    goals.set_defaults(run=_goals)

    sim_fold = verbs.add_parser("sim-fold", help="execute a goal's fold sequence in the simulator (oracle)")
    sim_fold.add_argument("goal", help="goal name from the goal file")
    sim_fold.add_argument("--goals", default="goals.yaml", help="goal file (default: the shipped config/goals.yaml)")
    sim_fold.add_argument("--seed", type=int, default=1, help="seed of the trial's randomised start and physics")
    sim_fold.add_argument("--grid", type=int, default=None, help="cloth vertices per side (default: config/sim.yaml)")
    sim_fold.add_argument("--out", default="out/sim-fold", help="folder for the pictures (default: out/sim-fold)")
    sim_fold.set_defaults(run=_sim_fold)

    # listed for --help; main() passes `defnet demo ...` on to defnet_ros.demo, whose flags they are
    verbs.add_parser("demo", help="the main job (make demo): fold a goal through the whole ROS graph; "
                     "flags: defnet demo --help")
    # likewise passed on to defnet_ros.goal_tool (it needs rclpy)
    verbs.add_parser("goal", help="on a running graph: `defnet goal publish FILE|NAME` sets the goal (a .npy / "
                     ".png height map or a goal of the library), `defnet goal capture --out FILE` saves the "
                     "current observation as one; flags: defnet goal --help")

    generate = verbs.add_parser("generate", help="generate training episodes in the simulator (HDF5 shards)")
    generate.add_argument("--out", required=True, help="folder of the shards (a rerun resumes: complete shards are kept)")
    generate.add_argument("--shards", type=int, required=True, help="number of shards")
    generate.add_argument("--episodes-per-shard", type=int, default=None, help="episodes in each shard (default 8)")
    generate.add_argument("--grid", type=int, default=None, help="cloth vertices per side (default: config/sim.yaml)")
    generate.add_argument("--seed", type=int, default=0, help="base seed; every episode's seed derives from it")
    generate.add_argument("--workers", type=int, default=1, help="worker processes")
    generate.add_argument("--ray", metavar="ADDRESS", default=None, help="run the shards on a Ray cluster (optional dependency)")
    generate.add_argument("--config", default=None, help="YAML file of GenerationConfig fields")
    generate.set_defaults(run=_generate)

    bench = verbs.add_parser("bench", help="print benchmark figures")
    bench.add_argument("what", choices=["sim", "robot", "policy", "graph"])
    bench.add_argument("--json", action="store_true", help="one JSON object on stdout")
    bench.add_argument("--grid", type=int, default=25)
    bench.add_argument("--actions", type=int, default=8, help="sim: pick-and-places to time")
    bench.add_argument("--targets", type=int, default=1000, help="robot: random IK targets")
    bench.add_argument("--nodes", type=int, default=1000, help="policy: roadmap nodes")
    bench.add_argument("--repeats", type=int, default=50, help="policy: timed steps")
    bench.add_argument("--seed", type=int, default=0)
    bench.add_argument("--model", default=None, help="graph: model folder (default: the shipped models/default)")
    bench.set_defaults(run=_bench)

    evaluate = verbs.add_parser("eval", help="DeFNet, its ablations and the baselines on the goals: the paper's tables")
    evaluate.add_argument("--goals", default="goals.yaml", help="goal file (default: the shipped config/goals.yaml)")
    evaluate.add_argument("--methods", default=None,
                          help="comma-separated methods of defnet, defnet_no_iim, ffn_no_subgoals, lsr_apm, oracle, "
                               "random (default: all)")
    evaluate.add_argument("--protocol", choices=("same_start", "fixed_goal"), default="same_start",
                          help="same_start (default, the paper's): each trial's goal is the oracle's fold of that "
                               "trial's own start; fixed_goal: one goal image per goal, made on the nominal towel")
    evaluate.add_argument("--trials", type=int, default=10, help="trials per (method, goal) (default 10)")
    evaluate.add_argument("--out", default="out/eval", help="results folder; a rerun resumes (default: out/eval)")
    evaluate.add_argument("--model", default=None, help="model folder (default: the shipped models/default)")
    evaluate.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    evaluate.add_argument("--grid", type=int, default=None, help="cloth vertices per side (default: config/sim.yaml)")
    evaluate.add_argument("--towel", type=_towel_sides, default=None, metavar="SIDE[xSIDE]",
                          help="the trials' towel in metres, e.g. 0.35 or 0.30x0.40 (default: config/sim.yaml's trials)")
    evaluate.add_argument("--seed", type=int, default=0, help="base seed of the trials (default 0)")
    evaluate.add_argument("--max-steps", type=int, default=None, help="action cap per episode (default: 2 x the goal's tier)")
    evaluate.add_argument("--min-action-px", type=float, default=10.0, help="shorter actions stop the IIM (default 10)")
    evaluate.add_argument("--policy", choices=("default", "paper"), default="default",
                          help="the policy settings the flags below start from: this project's defaults, or the "
                               "paper's DeFNet (PolicyConfig.paper: no heuristics, no action budget)")
    evaluate.add_argument("--extra-actions", type=int, default=None,
                          help="the IIM's action budget: the first plan's steps + this many; once those steps "
                               "are spent a replan is followed only if it fits in the rest (default 1)")
    evaluate.add_argument("--place-radius-px", type=float, default=None,
                          help="the FAM's place: the largest flow within this many px of the pick; 0: the flow "
                               "at the pick, FabricFlowNet's (default 4)")
    evaluate.add_argument("--place-gain", type=float, default=None,
                          help="the FAM's place: pick + this times the flow read there (default 1)")
    evaluate.add_argument("--flip-average", action=argparse.BooleanOptionalAction, default=None,
                          help="the FAM's flow: FlowNet averaged over the image's mirror flips (default on; "
                               "--no-flip-average: the network's own flow, FabricFlowNet's)")
    evaluate.add_argument("--skip-reached-subgoals", action=argparse.BooleanOptionalAction, default=None,
                          help="the IIM's action: towards the plan's first sub-goal the FAM still moves the towel "
                               "for, at least --min-action-px (default on; --no-skip-reached-subgoals: the first "
                               "sub-goal's, the paper's)")
    evaluate.add_argument("--sharpen-subgoals-m", type=float, default=None,
                          help="the FPM's sub-goals: a decoded one takes the start's, else the goal's, height "
                               "wherever it lies within this many metres of it (default 0.003; 0: as decoded)")
    evaluate.add_argument("--keep-plan", action=argparse.BooleanOptionalAction, default=None,
                          help="the IIM: a replan longer than the rest of the plan just acted on gives way to that "
                               "rest (default on; --no-keep-plan: every replan is followed, the paper's)")
    evaluate.add_argument("--goal-place", action=argparse.BooleanOptionalAction, default=None,
                          help="the FAM: an intermediate fold the goal image shows left alone at its place is "
                               "placed by the goal image's flow at its pick (default on; --no-goal-place: the "
                               "sub-goal's flow)")
    evaluate.add_argument("--no-figures", action="store_true", help="write the tables only")
    evaluate.set_defaults(run=_eval)
    train = verbs.add_parser("train", help="train a part (or all, in order) into a model folder",
                             description="Train into a model folder (vae.pt, flownet.pt, picknet.pt, apm.pt, lsr.npz, "
                                         "model.yaml, curves/). Settings: config/train.yaml, then --config, then flags.")
    train.add_argument("part", choices=["vae", "flownet", "picknet", "apm", "all"],
                       help="all = vae, flownet, picknet, build-lsr, apm")
    train.add_argument("--data", required=True, help="folder of shards written by `defnet generate`")
    train.add_argument("--out", required=True, help="model folder (created if missing)")
    train.add_argument("--config", default=None, help="YAML merged over config/train.yaml (sections vae, flownet, ...)")
    train.add_argument("--epochs", type=int, default=None)
    train.add_argument("--batch-size", type=int, default=None)
    train.add_argument("--lr", type=float, default=None, help="initial learning rate")
    train.add_argument("--device", default=None, help="cpu (default), cuda or cuda:N; multi-GPU: start with torchrun")
    train.add_argument("--workers", type=int, default=None, help="data loader worker processes")
    train.add_argument("--seed", type=int, default=None, help="seed of initialisation, shuffling and augmentation")
    train.add_argument("--val-fraction", type=float, default=None, help="share of episodes held out for validation")
    train.add_argument("--resume", action="store_true", help="continue from <out>/<part>_last.pt")
    train.set_defaults(run=_train)

    build_lsr = verbs.add_parser("build-lsr", help="build the latent space roadmap from a trained VAE")
    build_lsr.add_argument("--data", required=True, help="folder of shards (the model folder's training split is used)")
    build_lsr.add_argument("--model", required=True, help="model folder holding vae.pt; lsr.npz is written there")
    build_lsr.add_argument("--config", default=None, help="YAML merged over config/train.yaml (section lsr)")
    build_lsr.add_argument("--batch-size", type=int, default=None, help="encoding batch")
    build_lsr.add_argument("--device", default=None)
    build_lsr.set_defaults(run=_build_lsr)

    quality = verbs.add_parser("quality", help="held-out figures of a model folder on its validation split")
    quality.add_argument("--model", required=True, help="model folder (vae.pt, flownet.pt, picknet.pt, lsr.npz)")
    quality.add_argument("--data", required=True, help="shards to measure on: the episodes the model's split holds out")
    quality.add_argument("--json", action="store_true", help="one JSON object on stdout")
    quality.add_argument("--batch-size", type=int, default=32)
    quality.add_argument("--device", default="cpu")
    quality.add_argument("--place-radius-px", type=float, default=None,
                         help="read the place as the largest flow within this of the pick (default: the policy's, 4)")
    quality.add_argument("--place-gain", type=float, default=None,
                         help="scale the flow read there by this (default: the policy's, 1)")
    quality.add_argument("--flip-average", action=argparse.BooleanOptionalAction, default=None,
                         help="average FlowNet over the image's mirror flips (default: as the policy does, on)")
    quality.add_argument("--sharpen-subgoals-m", type=float, default=None,
                         help="sharpen the decoded sub-goals within this of the start's / goal's heights "
                              "(default: the policy's, 0.003; 0: as decoded)")
    quality.set_defaults(run=_quality)
    return parser


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["demo"]:
        return _ros_module("defnet_ros.demo", argv[1:])
    if argv[:1] == ["goal"]:
        return _ros_module("defnet_ros.goal_tool", argv[1:])
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except ConfigError as exc:
        print(f"defnet {args.verb}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
