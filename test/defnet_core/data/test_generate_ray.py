"""`defnet generate --ray ADDRESS` against a local Ray head started as a user with a cluster would
(`ray start --head`), compared with the local worker path for the same seed."""

import os
import secrets
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from defnet_core.cli import main as defnet
from defnet_core.data.shards import ShardReader, check_shard

pytest.importorskip("ray")
RAY = Path(sys.executable).parent / "ray"   # the venv's ray command line
ARGS = ["--shards", "2", "--episodes-per-shard", "1", "--grid", "5", "--seed", "4"]


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture(scope="module")
def ray_head(tmp_path_factory):
    """A one-CPU Ray head of its own (temp dir, port, no dashboard), stopped by `ray stop`."""
    if not RAY.exists():
        pytest.skip(f"no ray executable at {RAY}")
    # Ray's socket paths must stay short (107 bytes): a temp dir of its own under /tmp
    temp = Path(f"/tmp/ray_t{os.getpid()}")
    port = _free_port()
    # Ray's token authentication, with a token of this test's own (a cluster's nodes share one from
    # `ray get-auth-token --generate`): the head and this process, the driver, get it by RAY_AUTH_TOKEN
    saved = os.environ.get("RAY_AUTH_TOKEN")
    os.environ["RAY_AUTH_TOKEN"] = secrets.token_hex(32)
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    start = subprocess.run([str(RAY), "start", "--head", f"--port={port}", "--num-cpus=1", "--include-dashboard=false",
                            f"--temp-dir={temp}", "--disable-usage-stats"],
                           env=env, capture_output=True, text=True, timeout=180)
    try:
        assert start.returncode == 0, start.stdout + start.stderr
        yield f"127.0.0.1:{port}"
    finally:
        subprocess.run([str(RAY), "stop", "--force"], env=env,
                       capture_output=True, text=True, timeout=120)
        shutil.rmtree(temp, ignore_errors=True)
        if saved is None:
            os.environ.pop("RAY_AUTH_TOKEN", None)
        else:
            os.environ["RAY_AUTH_TOKEN"] = saved


def test_ray_shards_equal_the_local_workers(ray_head, tmp_path):
    on_ray, local = tmp_path / "ray", tmp_path / "local"
    assert defnet(["generate", "--out", str(on_ray), "--ray", ray_head, *ARGS]) == 0
    assert defnet(["generate", "--out", str(local), "--workers", "1", *ARGS]) == 0
    for index in range(2):
        name = f"shard_{index:05d}.h5"
        assert check_shard(on_ray / name, verify_data=True) is None
        ray_shard, local_shard = ShardReader(on_ray / name), ShardReader(local / name)
        assert ray_shard.info.n_transitions == local_shard.info.n_transitions > 0
        for field in ("particles_after", "obs_after", "action_m", "episode", "step"):
            np.testing.assert_array_equal(ray_shard.read(field), local_shard.read(field))
        assert set(np.unique(ray_shard.read("episode"))) == {index}   # one episode per shard
