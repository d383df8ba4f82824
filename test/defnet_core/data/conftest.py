"""Synthetic cloth for the data tests: a particle grid, the height map and mask it makes, transitions."""

from types import SimpleNamespace

import numpy as np
import pytest

from defnet_core.data.shards import Transition
from defnet_core.workspace import WorkspaceConfig

WORKSPACE = WorkspaceConfig()  # 200 px over 0.5 m: 2.5 mm/px
RADIUS = 0.004                 # particle radius: the rendered surface is this far above a particle
SPACING = 0.0125               # 25 x 25 particles over 0.30 m: one particle every 5 px
# the grid's centre sits on pixel (100, 100), so every particle sits on a pixel centre
CENTRE = WORKSPACE.pixel_to_table([100, 100])


def grid_particles(n=25, z=RADIUS):
    """(n*n, 3) particles; index = row * n + column, column along +x (+u), row along -y (+v)."""
    offsets = (np.arange(n) - n // 2) * SPACING
    x, y = np.meshgrid(CENTRE[0] + offsets, CENTRE[1] - offsets)
    return np.column_stack([x.ravel(), y.ravel(), np.full(n * n, z)])


def height_map(particles):
    """Each particle seen as a 5x5 px patch at its height + RADIUS; the highest one wins."""
    image = np.zeros((WORKSPACE.image_size_px,) * 2)
    u, v = np.rint(WORKSPACE.table_to_pixel(particles[:, :2])).astype(int).T
    for du in range(-2, 3):
        for dv in range(-2, 3):
            np.maximum.at(image, (v + dv, u + du), particles[:, 2] + RADIUS)
    return image


def cloth_mask(heights):
    return heights > 0.001


def transition(particles_before, particles_after, episode=0, step=0, colour=False, rng=None):
    """A Transition between two particle states, observed by height_map; pick = the first particle."""
    rng = np.random.default_rng(0) if rng is None else rng
    before, after = height_map(particles_before), height_map(particles_after)
    pick_m, place_m = particles_before[0, :2], particles_after[0, :2]
    action_m = np.concatenate([pick_m, place_m])
    action_px = WORKSPACE.table_to_pixel(action_m.reshape(2, 2)).ravel()
    size = WORKSPACE.image_size_px
    colours = {}
    if colour:
        colours = dict(colour_before=rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
                       colour_after=rng.integers(0, 256, (size, size, 3), dtype=np.uint8))
    return Transition(obs_before=before.astype(np.float32), obs_after=after.astype(np.float32),
                      mask_before=cloth_mask(before), mask_after=cloth_mask(after),
                      particles_before=particles_before.astype(np.float32),
                      particles_after=particles_after.astype(np.float32),
                      action_px=action_px, action_m=action_m, episode=episode, step=step, **colours)


@pytest.fixture(scope="session")
def cloth():
    return SimpleNamespace(workspace=WORKSPACE, radius=RADIUS, spacing=SPACING, grid_particles=grid_particles,
                           height_map=height_map, cloth_mask=cloth_mask, transition=transition)
