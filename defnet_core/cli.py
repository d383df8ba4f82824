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
    for tier, goals in library.by_tier().items():
        print(f"tier {tier}:")
        for goal in goals:
            print(f"  {goal.name:28s} {goal.description}")
    return 0


def _sim_fold(args) -> int:
    from sim_bridge.oracle import run_oracle_fold

    report = run_oracle_fold(args.goal, goals_path=args.goals, out_dir=Path(args.out), seed=args.seed,
                             grid=args.grid)
    print(report.summary())
    return 0


def _bench(args) -> int:
    if args.what == "sim":
        from sim_bridge.bench import bench_sim

        figures = bench_sim(grid=args.grid, n_actions=args.actions, seed=args.seed)
    elif args.what == "robot":
        from defnet_core.robot.bench import bench_robot

        figures = bench_robot(n=args.targets, seed=args.seed)
    else:  # argparse restricts the choices
        raise AssertionError(args.what)
    if args.json:
        print(json.dumps(figures))
    else:
        for key, value in figures.items():
            print(f"{key:32s} {value}")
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


def _demo(args) -> int:
    # Until the ROS graph exists the main job is the simulated oracle fold of one named goal.
    return _sim_fold(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="defnet", description="DeFNet towel folding: data, training, evaluation, simulation.")
    verbs = parser.add_subparsers(dest="verb", required=True)

    goals = verbs.add_parser("goals", help="list the goal library")
    goals.add_argument("--goals", default="goals.yaml", help="goal file (default: the shipped config/goals.yaml)")
    goals.set_defaults(run=_goals)

    for name, help_text, default_out in (("sim-fold", "execute a goal's fold sequence in the simulator (oracle)", "out/sim-fold"),
                                         ("demo", "the main job (make demo)", "out/demo")):
        verb = verbs.add_parser(name, help=help_text)
        if name == "sim-fold":
            verb.add_argument("goal", help="goal name from the goal file")
        else:
            verb.add_argument("--goal", default="diagonal_triangle", help="goal name (default: diagonal_triangle)")
        verb.add_argument("--goals", default="goals.yaml", help="goal file (default: the shipped config/goals.yaml)")
        verb.add_argument("--seed", type=int, default=1, help="seed of the trial's randomised start and physics")
        verb.add_argument("--grid", type=int, default=None, help="cloth vertices per side (default: config/sim.yaml)")
        verb.add_argument("--out", default=default_out, help=f"folder for the pictures (default: {default_out})")
        verb.set_defaults(run=_sim_fold if name == "sim-fold" else _demo)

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
    bench.add_argument("what", choices=["sim", "robot"])
    bench.add_argument("--json", action="store_true", help="one JSON object on stdout")
    bench.add_argument("--grid", type=int, default=25)
    bench.add_argument("--actions", type=int, default=8, help="sim: pick-and-places to time")
    bench.add_argument("--targets", type=int, default=1000, help="robot: random IK targets")
    bench.add_argument("--seed", type=int, default=0)
    bench.set_defaults(run=_bench)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except ConfigError as exc:
        print(f"defnet {args.verb}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
