"""numpy <-> ROS message conversion (cv_bridge is not installable from PyPI; this is its subset).

Images: the encodings the graph uses (DESIGN.md): 32FC1 height maps, 16UC1 Kinect depth in mm,
mono8 masks, bgr8 colour. Every decode validates the message and raises ``ImageFormatError``
naming the field and value, so a malformed frame is dropped with a reason rather than crashing.
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Pose, PoseArray
from sensor_msgs.msg import Image

# encoding -> (numpy dtype, channels)
ENCODINGS = {
    "32FC1": (np.dtype("<f4"), 1),
    "16UC1": (np.dtype("<u2"), 1),
    "mono8": (np.dtype("u1"), 1),
    "8UC1": (np.dtype("u1"), 1),
    "bgr8": (np.dtype("u1"), 3),
    "rgb8": (np.dtype("u1"), 3),
}


class ImageFormatError(ValueError):
    """An Image message cannot be decoded as asked; the message names the field and value."""


def image_to_numpy(msg: Image, expected_encodings: tuple[str, ...] | None = None) -> np.ndarray:
    """Decode an Image into an (H, W) or (H, W, C) array (a copy, native byte order)."""
    if expected_encodings is not None and msg.encoding not in expected_encodings:
        raise ImageFormatError(f"encoding {msg.encoding!r} not accepted here; expected one of {list(expected_encodings)}")
    if msg.encoding not in ENCODINGS:
        raise ImageFormatError(f"encoding {msg.encoding!r} not supported; supported: {sorted(ENCODINGS)}")
    dtype, channels = ENCODINGS[msg.encoding]
    if msg.height == 0 or msg.width == 0:
        raise ImageFormatError(f"empty image: height {msg.height}, width {msg.width}")
    row_bytes = msg.width * channels * dtype.itemsize
    if msg.step < row_bytes:
        raise ImageFormatError(f"step {msg.step} is less than width*channels*bytes = {row_bytes}")
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if data.size != msg.step * msg.height:
        raise ImageFormatError(f"data holds {data.size} bytes, step*height = {msg.step * msg.height}")
    rows = data.reshape(msg.height, msg.step)[:, :row_bytes]
    order = ">" if msg.is_bigendian else "<"
    array = np.ascontiguousarray(rows).view(dtype.newbyteorder(order) if dtype.itemsize > 1 else dtype)
    array = array.reshape(msg.height, msg.width, channels).astype(dtype.newbyteorder("="), copy=True)
    return array[..., 0] if channels == 1 else array


def numpy_to_image(array: np.ndarray, encoding: str, header=None) -> Image:
    """Encode an array as an Image of ``encoding`` (the array's dtype must fit the encoding)."""
    if encoding not in ENCODINGS:
        raise ImageFormatError(f"encoding {encoding!r} not supported; supported: {sorted(ENCODINGS)}")
    dtype, channels = ENCODINGS[encoding]
    array = np.asarray(array)
    shape_ok = array.ndim == 2 if channels == 1 else (array.ndim == 3 and array.shape[2] == channels)
    if not shape_ok:
        raise ImageFormatError(f"array of shape {array.shape} does not fit encoding {encoding!r}")
    if array.dtype != dtype.newbyteorder("="):
        raise ImageFormatError(f"array dtype {array.dtype} does not fit encoding {encoding!r} ({dtype})")
    msg = Image()
    if header is not None:
        msg.header = header
    msg.height, msg.width = int(array.shape[0]), int(array.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = msg.width * channels * dtype.itemsize
    msg.data = np.ascontiguousarray(array, dtype=dtype).tobytes()
    return msg


def points_to_pose_array(points_xyz, header=None, orientations_xyzw=None) -> PoseArray:
    """(K, 3) positions (and optional (K, 4) quaternions x, y, z, w) -> PoseArray."""
    points = np.asarray(points_xyz, dtype=np.float64).reshape(-1, 3)
    quats = (np.tile([0.0, 0.0, 0.0, 1.0], (len(points), 1)) if orientations_xyzw is None
             else np.asarray(orientations_xyzw, dtype=np.float64).reshape(-1, 4))
    msg = PoseArray()
    if header is not None:
        msg.header = header
    for p, q in zip(points, quats):
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = (float(c) for c in p)
        pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (float(c) for c in q)
        msg.poses.append(pose)
    return msg


def pose_array_to_points(msg: PoseArray) -> np.ndarray:
    """PoseArray -> (K, 3) positions."""
    return np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses], dtype=np.float64).reshape(-1, 3)
