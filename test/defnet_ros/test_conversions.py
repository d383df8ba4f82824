import numpy as np
import pytest
from sensor_msgs.msg import Image

from defnet_ros.conversions import (ImageFormatError, image_to_numpy, numpy_to_image, points_to_pose_array,
                                    pose_array_to_points)


@pytest.mark.parametrize("encoding, array", [
    ("32FC1", np.arange(12, dtype=np.float32).reshape(3, 4) / 7),
    ("16UC1", np.array([[0, 900, 65535]], dtype=np.uint16)),
    ("mono8", np.array([[0, 255], [1, 2]], dtype=np.uint8)),
    ("bgr8", np.arange(24, dtype=np.uint8).reshape(2, 4, 3)),
])
def test_round_trip(encoding, array):
    msg = numpy_to_image(array, encoding)
    assert (msg.height, msg.width) == array.shape[:2]
    np.testing.assert_array_equal(image_to_numpy(msg), array)


def test_big_endian_and_padded_rows():
    msg = Image(height=1, width=2, encoding="16UC1", is_bigendian=1, step=6)
    msg.data = bytes([0x03, 0x84, 0x00, 0x01, 0xFF, 0xFF])  # 900, 1, then two bytes of padding
    np.testing.assert_array_equal(image_to_numpy(msg), [[900, 1]])


def test_malformed_images_name_the_field():
    good = numpy_to_image(np.zeros((2, 2), np.float32), "32FC1")
    with pytest.raises(ImageFormatError, match="encoding '32FC1' not accepted"):
        image_to_numpy(good, expected_encodings=("16UC1",))
    short = Image(height=2, width=2, encoding="32FC1", step=8, data=bytes(8))
    with pytest.raises(ImageFormatError, match="data holds 8 bytes, step\\*height = 16"):
        image_to_numpy(short)
    with pytest.raises(ImageFormatError, match="encoding 'yuv422' not supported"):
        image_to_numpy(Image(height=1, width=1, encoding="yuv422", step=2, data=bytes(2)))
    with pytest.raises(ImageFormatError, match="dtype float64 does not fit"):
        numpy_to_image(np.zeros((2, 2)), "32FC1")


def test_pose_array_round_trip():
    points = np.array([[0.4, -0.1, 0.02], [0.5, 0.1, 0.03]])
    msg = points_to_pose_array(points)
    assert msg.poses[0].orientation.w == 1.0
    np.testing.assert_allclose(pose_array_to_points(msg), points)
