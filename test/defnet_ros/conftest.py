"""Fixtures of the node tests: a flat and a folded synthetic towel, and a tiny model whose roadmap
is the chain flat -> folded (defnet_ros.testing.build_tiny_model)."""

import pytest

from defnet_core.bench_policy import synthetic_observations
from defnet_core.workspace import WorkspaceConfig
from defnet_ros.testing import build_tiny_model


@pytest.fixture(scope="module")
def towels():
    flat, folded = synthetic_observations(WorkspaceConfig.load().image_size_px)
    return flat.height, folded.height


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory, towels):
    return build_tiny_model(tmp_path_factory.mktemp("model"), list(towels))
