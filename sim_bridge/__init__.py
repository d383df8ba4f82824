"""The simulated cloth cell: MuJoCo towel, simulated Kinect V2 and PGE-50 gripper, goal library, oracle folder (no ROS outside its node module)."""
