import pytest

from defnet_core.config import ConfigError, from_dict
from defnet_core.robot.config import JointLimitsConfig, MotionConfig, RobotConfig


def test_shipped_robot_yaml_loads_and_matches_the_defaults():
    config = RobotConfig.load()
    assert config == RobotConfig()
    assert config.rtde_backend.rate_hz == 125.0 and config.gripper.baudrate == 115200
    assert config.kinematics.tcp_offset_in_flange == (0.0, 0.0, 0.15)


def test_a_typo_names_the_section_and_the_key():
    with pytest.raises(ConfigError, match=r"robot.yaml.motion: unknown field\(s\) \['lift_hieght_m'\]"):
        from_dict(RobotConfig, {"motion": {"lift_hieght_m": 0.1}}, "robot.yaml")


def test_bad_values_name_the_field_and_the_value():
    with pytest.raises(ConfigError, match=r"velocity_max must be all > 0, got \(1, 1, 1, 1, 1, 0\)"):
        JointLimitsConfig(velocity_max=(1, 1, 1, 1, 1, 0))
    with pytest.raises(ConfigError, match="home_joints must be 6 finite numbers, got .*nan"):
        MotionConfig(home_joints=(0, 0, float("nan"), 0, 0, 0))
    with pytest.raises(ConfigError, match="sample_rate_hz must be in \\[10, 1000\\], got 5"):
        MotionConfig(sample_rate_hz=5)
    with pytest.raises(ConfigError, match="home_joints .* outside the joint position limits"):
        RobotConfig(motion=MotionConfig(home_joints=(0, 0, 3.5, 0, 0, 0)))
