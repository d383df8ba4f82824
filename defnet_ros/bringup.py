"""bringup: the whole DeFNet graph on the simulated cell, without the launch system.

``python -m defnet_ros.bringup [--model-dir MODEL] [--grid 9] [--param NODE:NAME:=VALUE ...]``
starts sim_cloth, kinect_ingest, fpm_planner, fam_proposer, ur5_driver and iim_coordinator, each in
its own process (``python -m defnet_ros.<node> --ros-args --params-file <config>/nodes.yaml`` plus
the overrides), prints every line they write prefixed with the node's name, and shuts them all down
(SIGINT, then SIGKILL after ``--stop-timeout``) on Ctrl-C or SIGTERM, or as soon as any node exits,
naming it and its exit code. Exit status: 0 after Ctrl-C / SIGTERM, 1 when a node died. The graph is
the one of launch/defnet_sim.launch.py (for full ROS 2 installs).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from defnet_core.config import default_model_dir, resolve_config_path

NODES = ("sim_cloth", "kinect_ingest", "fpm_planner", "fam_proposer", "ur5_driver", "iim_coordinator")
MODEL_NODES = ("fpm_planner", "fam_proposer")
SIM_CLOCK_OWNER = "sim_cloth"  # publishes /clock, so it alone runs on the wall clock


def node_commands(params_file: str | os.PathLike, model_dir: str | os.PathLike, grid: int | None = None,
                  use_sim_time: bool = True, params: list[str] = ()) -> dict[str, list[str]]:
    """{node: command line}; ``params`` are ``NODE:NAME:=VALUE`` overrides, applied last."""
    overrides: dict[str, list[str]] = {node: [] for node in NODES}
    for node in NODES:
        if node != SIM_CLOCK_OWNER:
            overrides[node].append(f"use_sim_time:={str(use_sim_time).lower()}")
    for node in MODEL_NODES:
        overrides[node].append(f"model_dir:={Path(model_dir).resolve()}")
    if grid is not None:
        overrides[SIM_CLOCK_OWNER].append(f"grid:={grid}")
    for param in params:
        node, sep, assignment = param.partition(":")
        if not sep or node not in NODES or ":=" not in assignment:
            raise ValueError(f"--param {param!r}: expected NODE:NAME:=VALUE with NODE one of {list(NODES)}")
        overrides[node].append(assignment)
    return {node: [sys.executable, "-m", f"defnet_ros.{node}", "--ros-args", "--params-file", str(params_file),
                   *[arg for value in overrides[node] for arg in ("-p", value)]] for node in NODES}


class ProcessGroup:
    """Named child processes whose output is printed line by line as ``[name] line``."""

    def __init__(self, commands: dict[str, list[str]], env: dict | None = None, out=None,
                 stop_timeout_s: float = 10.0):
        self.commands = commands
        self.env = env
        self.out = out if out is not None else sys.stdout
        self.stop_timeout_s = stop_timeout_s
        self.processes: dict[str, subprocess.Popen] = {}
        self._readers: list[threading.Thread] = []
        self._print_lock = threading.Lock()

    def say(self, name: str, line: str) -> None:
        with self._print_lock:
            self.out.write(f"[{name}] {line.rstrip()}\n")
            self.out.flush()

    def start(self) -> None:
        for name in self.commands:
            self.start_node(name)

    def start_node(self, name: str) -> subprocess.Popen:
        """Start (or start again, once it has exited) the child ``name``."""
        if name in self.processes and self.processes[name].poll() is None:
            raise RuntimeError(f"{name} is still running (pid {self.processes[name].pid})")
        # own session: a terminal's Ctrl-C reaches only bringup, which stops the nodes in order
        process = subprocess.Popen(self.commands[name], env=self.env, stdout=subprocess.PIPE,
                                   stderr=subprocess.STDOUT, text=True, bufsize=1, start_new_session=True)
        self.processes[name] = process
        reader = threading.Thread(target=self._relay, args=(name, process), daemon=True, name=f"relay-{name}")
        reader.start()
        self._readers.append(reader)
        self.say("bringup", f"started {name} (pid {process.pid})")
        return process

    def _relay(self, name: str, process: subprocess.Popen) -> None:
        for line in process.stdout:
            self.say(name, line)

    def dead(self) -> tuple[str, int] | None:
        """(name, exit code) of the first child that has exited, if any."""
        for name, process in self.processes.items():
            if process.poll() is not None:
                return name, process.returncode
        return None

    def wait(self, stop: threading.Event, poll_s: float = 0.1) -> int:
        """Until ``stop`` is set (0) or a child exits (1); then shut everything down."""
        while not stop.wait(poll_s):
            dead = self.dead()
            if dead is not None:
                self.say("bringup", f"{dead[0]} exited with code {dead[1]}: shutting the graph down")
                self.shutdown()
                return 1
        self.say("bringup", "shutting the graph down")
        self.shutdown()
        return 0

    def shutdown(self) -> None:
        """SIGINT to every child still running (last started first), SIGKILL to any still running
        ``stop_timeout_s`` later."""
        running = [(n, p) for n, p in reversed(self.processes.items()) if p.poll() is None]
        for _, process in running:
            process.send_signal(signal.SIGINT)
        deadline = time.monotonic() + self.stop_timeout_s
        for name, process in running:
            try:
                process.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.say("bringup", f"{name} did not stop within {self.stop_timeout_s:g} s of SIGINT: killing it")
                process.kill()
                process.wait()
        for reader in self._readers:
            reader.join(timeout=5.0)


def run(commands: dict[str, list[str]], env: dict | None = None, stop_timeout_s: float = 10.0) -> int:
    """Start ``commands`` and wait until SIGINT / SIGTERM (exit 0) or a child exits (exit 1)."""
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    # unbuffered: a node's print()s reach the terminal as they happen (ROS logs go to stderr anyway)
    env = {**(os.environ if env is None else env), "PYTHONUNBUFFERED": "1"}
    group = ProcessGroup(commands, env=env, stop_timeout_s=stop_timeout_s)
    try:
        group.start()
    except OSError as exc:
        group.say("bringup", f"could not start the graph: {exc}")
        group.shutdown()
        return 1
    return group.wait(stop)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m defnet_ros.bringup", description=__doc__.split("\n\n")[0])
    parser.add_argument("--model-dir", default=None,
                        help="model folder for fpm_planner and fam_proposer (default: the shipped models/default)")
    parser.add_argument("--params-file", default="nodes.yaml",
                        help="node parameters (a path, or a name in the config folder); default nodes.yaml")
    parser.add_argument("--grid", type=int, default=None, help="towel vertices per side (sim_cloth's grid)")
    parser.add_argument("--wall-time", action="store_true",
                        help="run the nodes on the wall clock instead of the simulator's /clock")
    parser.add_argument("--param", action="append", default=[], metavar="NODE:NAME:=VALUE",
                        help="a parameter override for one node (repeatable)")
    parser.add_argument("--stop-timeout", type=float, default=10.0,
                        help="seconds from SIGINT to SIGKILL at shutdown (default 10)")
    args = parser.parse_args(argv)
    args.model_dir = args.model_dir or str(default_model_dir())
    if not Path(args.model_dir).is_dir():
        parser.error(f"--model-dir {args.model_dir!r} is not a folder")
    if args.grid is not None and not 2 <= args.grid <= 64:
        parser.error(f"--grid must be in [2, 64], got {args.grid}")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        commands = node_commands(resolve_config_path(args.params_file), args.model_dir, args.grid,
                                 use_sim_time=not args.wall_time, params=args.param)
    except ValueError as exc:  # ConfigError (no such file) or a malformed --param
        print(f"bringup: {exc}", file=sys.stderr)
        return 2
    return run(commands, stop_timeout_s=args.stop_timeout)


if __name__ == "__main__":
    sys.exit(main())
