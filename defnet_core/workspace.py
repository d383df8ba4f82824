"""The table frame, the workspace ROI and the pixel <-> table-frame mapping of observations.

DESIGN.md: an observation is a top-down height map over a square ROI of the table; pixel (u, v)
maps linearly to table-frame (x, y). u is the column (+x), v the row (-y), pixel centres at
half-integers, so pixel (0, 0) covers the ROI's (-x, +y) corner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from defnet_core.config import load_config, require


@dataclass(frozen=True)
class WorkspaceConfig:
    table_origin_in_base: tuple[float, float, float] = (0.45, 0.0, 0.0)
    table_yaw_in_base: float = 0.0
    roi_side_m: float = 0.5
    image_size_px: int = 200

    def __post_init__(self):
        require(len(self.table_origin_in_base) == 3 and all(math.isfinite(float(c)) for c in self.table_origin_in_base),
                f"table_origin_in_base must be 3 finite numbers, got {self.table_origin_in_base!r}")
        require(math.isfinite(self.table_yaw_in_base), f"table_yaw_in_base must be finite, got {self.table_yaw_in_base!r}")
        require(0.05 <= self.roi_side_m <= 3.0, f"roi_side_m must be in [0.05, 3.0] m, got {self.roi_side_m!r}")
        require(isinstance(self.image_size_px, int) and 16 <= self.image_size_px <= 2048,
                f"image_size_px must be an int in [16, 2048], got {self.image_size_px!r}")

    @classmethod
    def load(cls, path="workspace.yaml") -> "WorkspaceConfig":
        return load_config(cls, path)

    @property
    def metres_per_pixel(self) -> float:
        return self.roi_side_m / self.image_size_px

    # --- pixel <-> table frame (x, y on the table surface) -------------------------------------
    def pixel_to_table(self, uv) -> np.ndarray:
        """(..., 2) pixel coordinates (u, v), float allowed -> (..., 2) table-frame metres."""
        uv = np.asarray(uv, dtype=np.float64)
        half = self.image_size_px / 2.0
        x = (uv[..., 0] + 0.5 - half) * self.metres_per_pixel
        y = (half - uv[..., 1] - 0.5) * self.metres_per_pixel
        return np.stack([x, y], axis=-1)

    def table_to_pixel(self, xy) -> np.ndarray:
        """(..., 2) table-frame metres -> (..., 2) float pixel coordinates (u, v); inverse of above."""
        xy = np.asarray(xy, dtype=np.float64)
        half = self.image_size_px / 2.0
        u = xy[..., 0] / self.metres_per_pixel + half - 0.5
        v = half - 0.5 - xy[..., 1] / self.metres_per_pixel
        return np.stack([u, v], axis=-1)

    def contains_table_xy(self, xy) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64)
        half = self.roi_side_m / 2.0
        return np.all(np.abs(xy) <= half, axis=-1)

    # --- table frame <-> base_link --------------------------------------------------------------
    @property
    def table_rotation_in_base(self) -> np.ndarray:
        c, s = math.cos(self.table_yaw_in_base), math.sin(self.table_yaw_in_base)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def table_to_base(self, xyz) -> np.ndarray:
        """(..., 3) points in the table frame -> base_link."""
        xyz = np.asarray(xyz, dtype=np.float64)
        return xyz @ self.table_rotation_in_base.T + np.asarray(self.table_origin_in_base)

    def base_to_table(self, xyz) -> np.ndarray:
        """(..., 3) points in base_link -> the table frame."""
        xyz = np.asarray(xyz, dtype=np.float64)
        return (xyz - np.asarray(self.table_origin_in_base)) @ self.table_rotation_in_base
