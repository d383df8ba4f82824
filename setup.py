"""One ament_python package, ``defnet_ros``, installing defnet_core, sim_bridge and defnet_ros.

``ros2 run defnet_ros <node>`` looks for ``<prefix>/lib/defnet_ros/<node>`` and the ament index
marker ``<prefix>/share/ament_index/resource_index/packages/defnet_ros``. colcon gets there through
setup.cfg's script dir; plain ``pip install .`` (what ``make`` does) only through ``data_files``, so
each node's launcher is written here at build time and installed as a data file.
"""

from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "defnet_ros"
# The ROS nodes this package declares: `ros2 run defnet_ros <name>` runs defnet_ros/<name>.py:main.
NODES = ["sim_cloth", "kinect_ingest", "fpm_planner", "fam_proposer", "ur5_driver", "iim_coordinator", "bringup"]

# The launcher finds the Python of its own prefix (<prefix>/lib/defnet_ros/../../bin/python3), so it
# works from a venv without activating it; elsewhere it falls back to the python3 on PATH.
LAUNCHER = """#!/bin/sh
here=$(dirname "$0")
python="$here/../../bin/python3"
[ -x "$python" ] || python=python3
exec "$python" -m defnet_ros.{node} "$@"
"""


def node_launchers():
    out = Path("build") / "ros_executables"
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for node in NODES:
        path = out / node
        path.write_text(LAUNCHER.format(node=node))
        path.chmod(0o755)
        paths.append(str(path))
    return paths


def requirements():
    lines = Path("requirements.txt").read_text().splitlines()
    return [line.strip() for line in lines if line.strip() and not line.startswith("#")]


def tree(folder):
    return [str(p) for p in sorted(Path(folder).glob("*")) if p.is_file()]


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["defnet_core*", "sim_bridge*", "defnet_ros*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", tree("config")),
        (f"share/{PACKAGE}/launch", tree("launch")),
        (f"share/{PACKAGE}/models/default", tree("models/default")),
        (f"share/{PACKAGE}/models/default/curves", tree("models/default/curves")),
        (f"lib/{PACKAGE}", node_launchers()),
    ],
    install_requires=requirements(),
    python_requires=">=3.10",
    zip_safe=False,
    entry_points={"console_scripts": ["defnet = defnet_core.cli:main"]},
)
