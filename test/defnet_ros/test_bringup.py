"""bringup: the node command lines, and the process group's output, death and shutdown handling.

The process-group tests run small Python children instead of the nodes (what is tested is bringup's
own job: prefixing, noticing a death, SIGINT then SIGKILL); the whole graph runs under the same
command lines in test_graph_multiprocess.py. The launch file is only compiled: the launch system
is not installable here.
"""

from __future__ import annotations

import io
import os
import py_compile
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from defnet_core.config import default_model_dir
from defnet_ros.bringup import NODES, ProcessGroup, node_commands, parse_args

REPO = Path(__file__).resolve().parents[2]


def child(code: str) -> list[str]:
    return [sys.executable, "-c", code]


def test_every_node_gets_the_params_file_and_its_overrides(tmp_path):
    commands = node_commands("/cfg/nodes.yaml", tmp_path, grid=9, params=["iim_coordinator:max_steps:=2"])
    assert list(commands) == list(NODES)
    for node, command in commands.items():
        assert command[:3] == [sys.executable, "-m", f"defnet_ros.{node}"]
        assert command[3:6] == ["--ros-args", "--params-file", "/cfg/nodes.yaml"]
    assert commands["sim_cloth"][6:] == ["-p", "grid:=9"]  # it owns /clock: no use_sim_time
    assert commands["fpm_planner"][6:] == ["-p", "use_sim_time:=true", "-p", f"model_dir:={tmp_path.resolve()}"]
    assert commands["iim_coordinator"][6:] == ["-p", "use_sim_time:=true", "-p", "max_steps:=2"]
    assert node_commands("n.yaml", tmp_path, use_sim_time=False)["ur5_driver"][6:] == ["-p", "use_sim_time:=false"]


@pytest.mark.parametrize("param", ["max_steps:=2", "nobody:max_steps:=2", "iim_coordinator:max_steps=2"])
def test_a_malformed_override_is_refused(tmp_path, param):
    with pytest.raises(ValueError, match="NODE:NAME:=VALUE"):
        node_commands("n.yaml", tmp_path, params=[param])


def test_arguments_are_checked(tmp_path, capsys):
    with pytest.raises(SystemExit):
        parse_args(["--model-dir", str(tmp_path / "missing")])
    assert "is not a folder" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parse_args(["--model-dir", str(tmp_path), "--grid", "1"])
    assert parse_args(["--model-dir", str(tmp_path), "--grid", "9"]).grid == 9
    assert parse_args([]).model_dir == str(default_model_dir())  # the shipped model by default


def test_output_is_prefixed_and_a_dying_node_shuts_the_rest_down():
    out = io.StringIO()
    group = ProcessGroup({"sleeper": child("print('up', flush=True); import time; time.sleep(60)"),
                          "crasher": child("import time, sys; time.sleep(0.5); print('bye', flush=True); sys.exit(3)")},
                         out=out, stop_timeout_s=5.0)
    group.start()
    try:
        assert group.wait(threading.Event()) == 1
    finally:
        group.shutdown()
    lines = out.getvalue().splitlines()
    assert "[sleeper] up" in lines and "[crasher] bye" in lines
    assert "[bringup] crasher exited with code 3: shutting the graph down" in lines
    assert group.processes["sleeper"].returncode is not None  # stopped by SIGINT (KeyboardInterrupt)


def test_a_node_that_ignores_sigint_is_killed_after_the_timeout():
    out = io.StringIO()
    group = ProcessGroup({"stubborn": child("import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); "
                                            "print('ready', flush=True); time.sleep(60)")},
                         out=out, stop_timeout_s=0.5)
    group.start()
    try:
        deadline = time.monotonic() + 10
        while "[stubborn] ready" not in out.getvalue() and time.monotonic() < deadline:
            time.sleep(0.05)
        group.shutdown()
    finally:
        if group.processes["stubborn"].poll() is None:
            group.processes["stubborn"].kill()
    assert group.processes["stubborn"].returncode == -signal.SIGKILL
    assert "[bringup] stubborn did not stop within 0.5 s of SIGINT: killing it" in out.getvalue()


def test_sigterm_to_bringup_stops_every_node_and_exits_0():
    """bringup.run in a process of its own: SIGTERM is forwarded as SIGINT to the children."""
    script = ("import sys; from defnet_ros.bringup import run; "
              "node = [sys.executable, '-c', 'import os, time; print(os.getpid(), flush=True); time.sleep(60)']; "
              "sys.exit(run({'a': node, 'b': node}, stop_timeout_s=5.0))")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    bringup = subprocess.Popen([sys.executable, "-c", script], env=env, stdout=subprocess.PIPE, text=True)
    pids = {}
    try:
        for line in bringup.stdout:
            name, _, rest = line.partition("] ")
            if name in ("[a", "[b"):
                pids[name[1:]] = int(rest)
            if len(pids) == 2:
                break
        os.kill(bringup.pid, signal.SIGTERM)
        rest = bringup.communicate(timeout=20)[0]
    finally:
        if bringup.poll() is None:
            bringup.kill()
            bringup.wait()
        for pid in pids.values():
            try:
                os.kill(pid, signal.SIGKILL)  # only if bringup left one behind (the test then fails below)
            except ProcessLookupError:
                pass
    assert bringup.returncode == 0
    assert "[bringup] shutting the graph down" in rest
    assert "[bringup] a did not stop" not in rest and "[bringup] b did not stop" not in rest
    assert len(pids) == 2


def test_the_launch_file_compiles():
    py_compile.compile(str(REPO / "launch" / "defnet_sim.launch.py"), doraise=True)
