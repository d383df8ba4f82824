"""The simulated cell as the policy, data generation and evaluation see it.

A towel and the PGE-50 gripper (:class:`~sim_bridge.cloth.ClothSim`), the Kinect V2 over them
(:class:`~sim_bridge.kinect.SimKinect`, mounted where ``config/camera.yaml`` says) and the height
mapper of ``defnet_core.perception`` that serves the real Kinect too: ``observe()`` gives exactly
the observation a policy would get on the real cell, ``execute()`` one pick-and-place.

Every :meth:`SimCell.reset` draws a towel (size, pose, physics: ClothSim) and the depth noise's
sigma (sim.yaml's ``sensor``); a towel of another size than the last one rebuilds the MuJoCo scene,
and with it the Kinect's renderers, which are bound to the model.
"""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np

from defnet_core.perception import HeightMapObservation, HeightMapper, KinectConfig
from defnet_core.workspace import WorkspaceConfig
from sim_bridge.cloth import ClothSim, PickPlaceResult, SimConfig
from sim_bridge.kinect import SimKinect, mujoco_camera_pose

# The sensor's draws come from a stream of their own (seeded by the reset's seed and this), so the
# towel's draws of a seed are the same whether the sensor is randomised or not.
_SENSOR_STREAM = 1


def _midpoint(value: tuple[float, float]) -> tuple[float, float]:
    return ((value[0] + value[1]) / 2,) * 2


def nominal_config(config: SimConfig) -> SimConfig:
    """``config`` without randomisation: every range at its midpoint (the sides at
    :meth:`~sim_bridge.cloth.ClothConfig.nominal_sides`), the towel centred and square to the table.
    Goal states are made on this towel; trials randomise around it (:func:`trial_config`)."""
    cloth = config.cloth
    middle = {name: _midpoint(getattr(cloth, name)) for name in ("mass_kg", "friction", "edge_damping")}
    side_x, side_y = cloth.nominal_sides()
    cloth = dataclasses.replace(cloth, start_offset_m=0.0, start_yaw_rad=0.0, side_x_m=(side_x, side_x),
                                side_y_m=(side_y, side_y), **middle)
    sigma = config.sensor.depth_sigma_mm
    sensor = dataclasses.replace(config.sensor, depth_sigma_mm=None if sigma is None else _midpoint(sigma))
    return dataclasses.replace(config, cloth=cloth, sensor=sensor)


def trial_config(config: SimConfig) -> SimConfig:
    """The cell of evaluation-like runs: ``config`` with its ``trials`` section applied: the trials'
    towel sides (a goal state made on the nominal towel is compared with a trial's particles
    material point by material point, so both must be one towel size) and start yaw range, where
    set. Everything else (offset, physics, sensor noise) is drawn from the configured ranges."""
    cloth, trials = config.cloth, config.trials
    changes = {name: (getattr(trials, name),) * 2 for name in ("side_x_m", "side_y_m")
               if getattr(trials, name) is not None}
    if trials.start_yaw_rad is not None:
        changes["start_yaw_rad"] = trials.start_yaw_rad
    if changes.keys() & {"side_x_m", "side_y_m"}:  # a fixed towel is not held to the drawn ones' aspect ratio
        x, y = changes.get("side_x_m", cloth.side_x_m), changes.get("side_y_m", cloth.side_y_m)
        changes["max_aspect_ratio"] = max(cloth.max_aspect_ratio, max(x[1], y[1]) / min(x[0], y[0]))
    return dataclasses.replace(config, cloth=dataclasses.replace(cloth, **changes))


class SimCell:
    def __init__(self, sim_config: SimConfig | None = None, kinect_config: KinectConfig | None = None,
                 workspace: WorkspaceConfig | None = None, seed: int = 0):
        self.workspace = workspace or WorkspaceConfig.load()
        self.kinect_config = kinect_config or KinectConfig.load()
        camera = mujoco_camera_pose(self.kinect_config.mount.extrinsics)
        self.sim = ClothSim(sim_config, self.workspace, camera=camera, seed=seed)
        self.kinect = self._make_kinect()
        self._reseed_sensor(seed)
        # the configured mount, as on the real cell (the sim camera was placed there)
        self.height_mapper = HeightMapper.from_config(self.kinect_config, self.workspace)

    def _make_kinect(self) -> SimKinect:
        return SimKinect(self.sim.model, self.sim.data, ClothSim.CAMERA_NAME, self.kinect_config)

    def reset(self, seed: int) -> None:
        """A new towel (size, start pose and physics drawn from ``seed``) and the sensor noise
        restarted with a sigma drawn from ``seed``. A towel of another size rebuilds the scene and
        the Kinect; one of the same size costs what a reset always did."""
        model = self.sim.model
        self.sim.reset(seed)
        if self.sim.model is not model:
            self.kinect.close()
            self.kinect = self._make_kinect()
        self._reseed_sensor(seed)

    def _reseed_sensor(self, seed: int) -> None:
        sigma_range = self.sim.config.sensor.depth_sigma_mm
        if sigma_range is None:  # camera.yaml's sigma
            self.depth_sigma_mm = self.kinect_config.noise.sigma_mm
            self.kinect.reseed(seed)
            return
        rng = np.random.default_rng((int(seed), _SENSOR_STREAM))
        self.depth_sigma_mm = float(rng.uniform(*sigma_range))
        if "sigma_mm" in inspect.signature(self.kinect.reseed).parameters:
            self.kinect.reseed(seed, sigma_mm=self.depth_sigma_mm)
        else:  # a SimKinect whose reseed takes no sigma: the same through its noise config
            self.kinect.reseed(seed)
            noise = dataclasses.replace(self.kinect.config.noise, sigma_mm=self.depth_sigma_mm)
            self.kinect.config = dataclasses.replace(self.kinect.config, noise=noise)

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
