import numpy as np
import pytest

from defnet_core.config import ConfigError, from_dict
from defnet_core.workspace import WorkspaceConfig


def test_pixel_table_mapping_by_hand():
    ws = WorkspaceConfig(roi_side_m=0.5, image_size_px=200)
    assert ws.metres_per_pixel == pytest.approx(0.0025)
    # pixel (0, 0) is the centre of the (-x, +y) corner pixel
    np.testing.assert_allclose(ws.pixel_to_table([0, 0]), [-0.25 + 0.00125, 0.25 - 0.00125])
    # the ROI centre lies between pixels 99 and 100
    np.testing.assert_allclose(ws.pixel_to_table([99.5, 99.5]), [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(ws.table_to_pixel([0.1, -0.05]), [139.5, 119.5])


def test_round_trip_and_base_transform():
    ws = WorkspaceConfig(table_origin_in_base=(0.4, -0.1, 0.02), table_yaw_in_base=np.pi / 2)
    rng = np.random.default_rng(0)
    uv = rng.uniform(0, 200, size=(50, 2))
    np.testing.assert_allclose(ws.table_to_pixel(ws.pixel_to_table(uv)), uv, atol=1e-9)
    # yaw pi/2: table +x is base +y
    np.testing.assert_allclose(ws.table_to_base([0.1, 0.0, 0.0]), [0.4, 0.0, 0.02], atol=1e-12)
    p = rng.normal(size=(10, 3))
    np.testing.assert_allclose(ws.base_to_table(ws.table_to_base(p)), p, atol=1e-12)


def test_bad_values_name_the_field():
    with pytest.raises(ConfigError, match="roi_side_m"):
        WorkspaceConfig(roi_side_m=-1.0)
    with pytest.raises(ConfigError, match="unknown field.*roi_sid"):
        from_dict(WorkspaceConfig, {"roi_sid": 0.5}, "workspace.yaml")


def test_shipped_file_loads():
    ws = WorkspaceConfig.load()
    assert ws.image_size_px == 200
