"""The nodes that need no model load no torch: each imported in a fresh interpreter (importing
torch costs a node seconds of start-up and hundreds of MB)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def imports_torch(module: str) -> bool:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
    out = subprocess.run([sys.executable, "-c", f"import sys, {module}; print('torch' in sys.modules)"], env=env,
                         capture_output=True, text=True, timeout=120, check=True).stdout
    return out.strip() == "True"


@pytest.mark.parametrize("module", ["defnet_ros.kinect_ingest", "defnet_ros.ur5_driver", "defnet_ros.sim_cloth"])
def test_a_node_without_a_model_does_not_import_torch(module):
    assert not imports_torch(module)


@pytest.mark.xfail(strict=True, reason="defnet_core.iim and defnet_core.policy (IIMRun, Action, check_goal_image) "
                   "import torch at module level")
def test_the_coordinator_does_not_import_torch():
    assert not imports_torch("defnet_ros.iim_coordinator")


def test_the_model_nodes_do_import_torch():
    """The check above can tell: a model node does import it."""
    assert imports_torch("defnet_ros.fpm_planner")
