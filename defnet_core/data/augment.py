"""Rotation / shift augmentation of a flow training sample, applied to images and flow consistently.

REFERENCE.md (FabricFlowNet): with probability 0.9 rotate by up to +-5 deg and shift by up to +-5 px.
One rigid map p' = L p + t (pixel coordinates, rotation about the image centre) moves every image of a
sample, the positions of the flow field and its mask, and any labelled points (a pick pixel). A
particle at p that the action moves to p + f lands, after the map, at L p + t and L (p + f) + t, so
the flow vectors themselves turn by L: f' = L f.

With ``dihedral`` the map also turns the sample by a random multiple of 90 deg and mirrors it with
probability 1/2 (an element of the square's symmetry group D4, about the image centre): a square
towel seen from above folds the same in every one of those frames. The shipped FlowNet, trained
without them, learnt a direction of its own (the flow read at the pick covers a median 0.90 of the
long folds going up the image, 0.97 of those going down); trained with them its direction moved
rather than went, and the closed loop did not improve, so it is off by default (BENCHMARKS.md,
"Place gain and the FlowNet's direction").
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from defnet_core.config import require


@dataclass(frozen=True)
class AugmentConfig:
    probability: float = 0.9
    max_rotation_deg: float = 5.0
    max_shift_px: float = 5.0
    dihedral: bool = False  # also a random quarter turn and mirror (D4) of the sample

    def __post_init__(self):
        require(0.0 <= self.probability <= 1.0, f"probability must be in [0, 1], got {self.probability!r}")
        require(0.0 <= self.max_rotation_deg <= 180.0,
                f"max_rotation_deg must be in [0, 180], got {self.max_rotation_deg!r}")
        require(0.0 <= self.max_shift_px <= 100.0, f"max_shift_px must be in [0, 100], got {self.max_shift_px!r}")
        require(isinstance(self.dihedral, bool), f"dihedral must be a bool, got {self.dihedral!r}")


def rigid_transform(angle_deg: float, shift_px, image_size: int) -> np.ndarray:
    """The 2x3 map p' = L p + t: rotate by ``angle_deg`` (counter-clockwise as displayed) about the
    image centre, then shift by ``shift_px`` (du, dv). Pixel centres sit at integer coordinates."""
    centre = ((image_size - 1) / 2.0, (image_size - 1) / 2.0)
    matrix = cv2.getRotationMatrix2D(centre, float(angle_deg), 1.0)
    matrix[:, 2] += np.asarray(shift_px, dtype=np.float64)
    return matrix


def mirror_transform(image_size: int) -> np.ndarray:
    """The 2x3 map u' = (S - 1) - u, v' = v: the mirror about the image's vertical centre line."""
    return np.array([[-1.0, 0.0, image_size - 1.0], [0.0, 1.0, 0.0]])


def compose(outer: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """The 2x3 map ``outer`` after ``inner``."""
    return outer @ np.vstack([inner, [0.0, 0.0, 1.0]])


def sample_transform(rng: np.random.Generator, config: AugmentConfig, image_size: int) -> np.ndarray | None:
    """A random map per ``config``, or None (leave the sample as it is) with probability
    1 - ``config.probability``."""
    if rng.random() >= config.probability:
        return None
    angle = rng.uniform(-config.max_rotation_deg, config.max_rotation_deg)
    shift = rng.uniform(-config.max_shift_px, config.max_shift_px, size=2)
    if not config.dihedral:
        return rigid_transform(angle, shift, image_size)
    quarter_turns, mirrored = int(rng.integers(4)), bool(rng.integers(2))
    matrix = rigid_transform(angle + 90.0 * quarter_turns, shift, image_size)
    return compose(matrix, mirror_transform(image_size)) if mirrored else matrix


@dataclass
class FlowSample:
    """Images (H, W) float32 (e.g. current and sub-goal height maps), the flow (H, W, 2) float32 from
    the first image to the second, its mask (H, W), and optional labelled pixels (K, 2) (u, v)."""

    images: list[np.ndarray]
    flow: np.ndarray
    mask: np.ndarray
    points: np.ndarray | None = None


def apply_transform(matrix: np.ndarray, sample: FlowSample) -> FlowSample:
    """``sample`` moved by the 2x3 map ``matrix``; pixels moved in from outside are 0 (bare table,
    no flow, off the mask).

    Images are resampled bilinearly; the flow and the mask by nearest neighbour, because they are
    per-pixel labels: bilinear sampling would blend the flow of the cloth's edge with the zero flow
    off the cloth.
    """
    height, width = sample.mask.shape
    size = (width, height)

    def warp(image, interpolation):
        return cv2.warpAffine(image, matrix, size, flags=interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    linear = matrix[:, :2]
    images = [warp(np.asarray(image, dtype=np.float32), cv2.INTER_LINEAR) for image in sample.images]
    flow = warp(np.asarray(sample.flow, dtype=np.float32), cv2.INTER_NEAREST) @ linear.T.astype(np.float32)
    mask = warp(np.asarray(sample.mask, dtype=np.uint8), cv2.INTER_NEAREST).astype(sample.mask.dtype)
    points = None
    if sample.points is not None:
        points = np.asarray(sample.points, dtype=np.float64) @ linear.T + matrix[:, 2]
    return FlowSample(images=images, flow=flow.astype(np.float32), mask=mask, points=points)


def augment(sample: FlowSample, rng: np.random.Generator, config: AugmentConfig) -> FlowSample:
    """``sample`` under a random map drawn from ``rng`` per ``config`` (square images)."""
    matrix = sample_transform(rng, config, sample.mask.shape[0])
    return sample if matrix is None else apply_transform(matrix, sample)
