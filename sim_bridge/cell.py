"""The simulated cell as the policy, data generation and evaluation see it.

A towel and the PGE-50 gripper (:class:`~sim_bridge.cloth.ClothSim`), the Kinect V2 over them
(:class:`~sim_bridge.kinect.SimKinect`, mounted where ``config/camera.yaml`` says) and the height
mapper of ``defnet_core.perception`` that serves the real Kinect too: ``observe()`` gives exactly
the observation a policy would get on the real cell, ``execute()`` one pick-and-place.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from defnet_core.perception import HeightMapObservation, HeightMapper, KinectConfig
from defnet_core.workspace import WorkspaceConfig
from sim_bridge.cloth import ClothSim, PickPlaceResult, SimConfig
from sim_bridge.kinect import SimKinect, mujoco_camera_pose


def nominal_config(config: SimConfig) -> SimConfig:
    """``config`` without randomisation: every range at its midpoint, the towel centred and square
    to the table. Goal states are made on this towel; trials randomise around it."""
    cloth = config.cloth
    middle = {name: ((getattr(cloth, name)[0] + getattr(cloth, name)[1]) / 2,) * 2
              for name in ("mass_kg", "friction", "edge_damping")}
    cloth = dataclasses.replace(cloth, start_offset_m=0.0, start_yaw_rad=0.0, **middle)
    return dataclasses.replace(config, cloth=cloth)


class SimCell:
    def __init__(self, sim_config: SimConfig | None = None, kinect_config: KinectConfig | None = None,
                 workspace: WorkspaceConfig | None = None, seed: int = 0):
        self.workspace = workspace or WorkspaceConfig.load()
        self.kinect_config = kinect_config or KinectConfig.load()
        camera = mujoco_camera_pose(self.kinect_config.mount.extrinsics)
        self.sim = ClothSim(sim_config, self.workspace, camera=camera, seed=seed)
        self.kinect = SimKinect(self.sim.model, self.sim.data, ClothSim.CAMERA_NAME, self.kinect_config)
        self.kinect.reseed(seed)
        # the configured mount, as on the real cell (the sim camera was placed there)
        self.height_mapper = HeightMapper.from_config(self.kinect_config, self.workspace)

    def reset(self, seed: int) -> None:
        """A new towel (start pose and physics drawn from ``seed``) and the sensor noise restarted."""
        self.sim.reset(seed)
        self.kinect.reseed(seed)

    def observe(self) -> HeightMapObservation:
        return self.height_mapper(self.kinect.render_depth())

    def execute(self, pick_xy, place_xy) -> PickPlaceResult:
        """One pick-and-place between table-frame points (metres)."""
        return self.sim.pick_and_place(pick_xy, place_xy)

    def particles(self) -> np.ndarray:
        """(N, 3) particle positions in the table frame."""
        return self.sim.particles_table()

    def close(self) -> None:
        self.kinect.close()
