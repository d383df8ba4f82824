"""The simulated cloth cell: MuJoCo towel, simulated Kinect V2 and PGE-50 gripper, goal library, oracle folder (no ROS outside its node module)."""

import os

# The cell renders offscreen only; EGL works headless (Mesa llvmpipe on a CPU-only machine). Set
# before anything imports mujoco, unless the user chose another back end.
os.environ.setdefault("MUJOCO_GL", "egl")
