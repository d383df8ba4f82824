"""The DDP code path, for real: two CPU processes (gloo) started by torchrun train the tiny VAE."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[3]


def test_torchrun_with_two_processes_trains_and_only_rank_0_writes(tiny_data, tiny_config, tmp_path):
    torchrun = Path(sys.executable).with_name("torchrun")
    assert torchrun.is_file() or shutil.which("torchrun"), "torchrun comes with torch"
    out = tmp_path / "model"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    result = subprocess.run([str(torchrun), "--standalone", "--nproc_per_node", "2", "-m", "defnet_core.cli", "train",
                             "vae", "--data", str(tiny_data), "--out", str(out), "--config", str(tiny_config)],
                            capture_output=True, text=True, env=env, timeout=240, cwd=REPO)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.count("vae      ->") == 1  # rank 0 reports
    record = yaml.safe_load((out / "model.yaml").read_text())["vae"]
    assert record["processes"] == 2 and record["epochs"] == 2
    assert sorted(p.name for p in out.iterdir()) == ["curves", "model.yaml", "vae.pt", "vae_last.pt"]
