"""The install lays out what `ros2 run defnet_ros <node>` and ament_index need, for every node."""

import ast
import importlib
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PREFIX = Path(sys.prefix)


def declared_nodes():
    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "NODES" for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError("setup.py declares no NODES")


NODES = declared_nodes()


def test_ament_index_marker_and_share():
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    os.environ["AMENT_PREFIX_PATH"] = str(PREFIX)
    assert (PREFIX / "share/ament_index/resource_index/packages/defnet_ros").is_file()
    assert Path(get_package_prefix("defnet_ros")) == PREFIX
    share = Path(get_package_share_directory("defnet_ros"))
    assert (share / "package.xml").is_file()
    assert (share / "config" / "workspace.yaml").is_file()
    assert (share / "config" / "goals.yaml").is_file()


@pytest.mark.parametrize("node", NODES)
def test_node_executable(node):
    launcher = PREFIX / "lib" / "defnet_ros" / node
    assert launcher.is_file(), f"{launcher} missing: reinstall with make"
    assert os.access(launcher, os.X_OK)
    assert f"-m defnet_ros.{node}" in launcher.read_text()
    module = importlib.import_module(f"defnet_ros.{node}")
    assert callable(module.main)


def test_cli_entry_point():
    assert os.access(PREFIX / "bin" / "defnet", os.X_OK)


def test_the_default_model_is_installed_with_the_package():
    # an installed defnet (no checkout) finds it: defnet_core.config.default_model_dir's last resort
    share = PREFIX / "share/defnet_ros/models/default"
    for name in ("vae.pt", "flownet.pt", "picknet.pt", "apm.pt", "lsr.npz", "model.yaml", "README.md",
                 "curves/vae_loss.csv"):
        assert (share / name).is_file(), name
    assert not list(share.glob("*_last.pt"))  # resume checkpoints are not shipped
