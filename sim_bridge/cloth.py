"""The simulated cloth cell: a MuJoCo towel on the table and the simulated PGE-50 gripper.

MuJoCo's world frame is the UR5's ``base_link`` (not ``base``, which is rotated pi about z). The
table's top surface is the plane z = 0 of the table frame of :class:`WorkspaceConfig`: a plane geom,
not a box, because a flex touches a plane with one contact per vertex but a box with three per
triangle (625 vs 3456 contacts for the flat 25 x 25 towel, half the cost of a step).

The towel is a ``flexcomp dim="2"`` (a grid, see :func:`_union_jack_grid`) with inextensible edges
(``<edge equality>``) and self-collision, integrated with implicitfast and the Newton solver
(REFERENCE.md, "MuJoCo cloth": without self-collision the top layer falls through the lower one).
The gripper is a mocap body with no collision geometry; grasping is one predeclared ``connect``
equality between the mocap and a vertex body, pointed at the vertex nearest the fingertip and
switched on (REFERENCE.md).

Speed (REFERENCE.md: speed is the simulator's main problem; nearly all the time is in mj_step, most
of it in the contact solve): a gripper without geometry can move freely while it holds nothing, so
:meth:`ClothSim.pick_and_place` only simulates while it holds the cloth and after the release until
the cloth is quiet, and the held point follows one smooth arc instead of stopping between lift,
carry and lower.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np
from ruckig import InputParameter, Result, Ruckig, Trajectory
from scipy.spatial.transform import Rotation

from defnet_core.config import load_config, require
from defnet_core.robot.trajectory import fold_arc
from defnet_core.workspace import WorkspaceConfig


class SimInputError(ValueError):
    """A command to the simulated cell is invalid (NaN, wrong shape, out of range)."""


class PickOutsideCloth(SimInputError):
    """No cloth vertex lies within the grasp radius of the pick point."""


class OutsideWorkspace(SimInputError):
    """A pick or place point lies outside the workspace ROI."""


class SimulationUnstable(RuntimeError):
    """The cloth state became NaN or its vertices faster than the configured bound."""


def _is_range(value) -> bool:
    return (isinstance(value, tuple) and len(value) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
            and value[0] <= value[1])


def _check_range(value, name: str, lowest: float, highest: float) -> None:
    require(_is_range(value) and lowest <= value[0] and value[1] <= highest,
            f"{name} must be a range [low, high] with {lowest} <= low <= high <= {highest}, got {value!r}")


def _check_number(value, name: str, lowest: float, highest: float) -> None:
    require(isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            and lowest <= value <= highest, f"{name} must be a number in [{lowest}, {highest}], got {value!r}")


@dataclass(frozen=True)
class ClothConfig:
    """The towel: size, grid and the material ranges that :meth:`ClothSim.reset` draws from.

    Ranges are ``[low, high]``; a range of width 0 is no randomisation. A side given as one number
    is a fixed side (stored as the range ``(x, x)``). The sides are drawn so that the longer one is
    at most ``max_aspect_ratio`` times the shorter (see :meth:`draw_sides`).
    """

    side_x_m: tuple[float, float] = (0.25, 0.40)  # along table +x in the start pose (s of the goal library)
    side_y_m: tuple[float, float] = (0.25, 0.40)  # along table +y (t)
    max_aspect_ratio: float = 1.5          # drawn sides: max(x, y) / min(x, y) <= this
    vertices_x: int = 25
    vertices_y: int = 25
    particle_radius_m: float = 0.004       # contact radius; a layer is two radii thick
    mass_kg: tuple[float, float] = (0.08, 0.12)
    friction: tuple[float, float] = (0.8, 1.2)       # cloth-cloth and cloth-table sliding friction
    edge_damping: tuple[float, float] = (0.0, 0.002)  # N s/m along each edge (how lively the towel is)
    air_drag: float = 0.002                # N s/m per vertex, damps motion relative to still air
    start_offset_m: float = 0.02           # start centre drawn uniformly in [-a, a]^2 around the ROI centre
    start_yaw_rad: float = 0.3             # start yaw drawn uniformly in [-a, a]
    rgba: tuple[float, float, float, float] = (0.2, 0.45, 0.8, 1.0)

    def __post_init__(self):
        for name in ("side_x_m", "side_y_m"):
            value = getattr(self, name)
            if isinstance(value, (int, float)) and not isinstance(value, bool):  # one number: a fixed side
                object.__setattr__(self, name, (float(value), float(value)))
            _check_range(getattr(self, name), name, 0.02, 2.0)
        _check_number(self.max_aspect_ratio, "max_aspect_ratio", 1.0, 10.0)
        (low_x, high_x), (low_y, high_y), ratio = self.side_x_m, self.side_y_m, self.max_aspect_ratio
        require(low_x <= ratio * high_y and low_y <= ratio * high_x,
                f"side_x_m {self.side_x_m!r} and side_y_m {self.side_y_m!r} admit no towel with "
                f"max(x, y) / min(x, y) <= max_aspect_ratio {ratio!r}")
        for name in ("vertices_x", "vertices_y"):
            value = getattr(self, name)
            require(isinstance(value, int) and not isinstance(value, bool) and 3 <= value <= 64,
                    f"{name} must be an int in [3, 64], got {value!r}")
        spacing = min(low_x / (self.vertices_x - 1), low_y / (self.vertices_y - 1))
        _check_number(self.particle_radius_m, "particle_radius_m", 1e-4, 0.05)
        require(self.particle_radius_m < spacing,
                f"particle_radius_m {self.particle_radius_m!r} must be below the vertex spacing {spacing:.4f} m")
        _check_range(self.mass_kg, "mass_kg", 1e-4, 10.0)
        _check_range(self.friction, "friction", 0.0, 5.0)
        _check_range(self.edge_damping, "edge_damping", 0.0, 1.0)
        _check_number(self.air_drag, "air_drag", 0.0, 1.0)
        _check_number(self.start_offset_m, "start_offset_m", 0.0, 1.0)
        _check_number(self.start_yaw_rad, "start_yaw_rad", 0.0, math.pi)
        require(isinstance(self.rgba, tuple) and len(self.rgba) == 4
                and all(isinstance(c, (int, float)) and 0.0 <= c <= 1.0 for c in self.rgba),
                f"rgba must be 4 numbers in [0, 1], got {self.rgba!r}")

    @property
    def grid_shape(self) -> tuple[int, int]:
        return (self.vertices_x, self.vertices_y)

    @property
    def layer_height_m(self) -> float:
        return 2.0 * self.particle_radius_m

    @property
    def fixed_size(self) -> bool:
        """Every reset's towel has the same size (both side ranges of width 0)."""
        return self.side_x_m[0] == self.side_x_m[1] and self.side_y_m[0] == self.side_y_m[1]

    def _feasible_x(self) -> tuple[float, float]:
        """The side_x values for which some side_y of its range keeps the aspect ratio."""
        ratio = self.max_aspect_ratio
        return max(self.side_x_m[0], self.side_y_m[0] / ratio), min(self.side_x_m[1], self.side_y_m[1] * ratio)

    def _feasible_y(self, x: float) -> tuple[float, float]:
        ratio = self.max_aspect_ratio
        return max(self.side_y_m[0], x / ratio), min(self.side_y_m[1], x * ratio)

    def draw_sides(self, rng: np.random.Generator) -> tuple[float, float]:
        """(side_x, side_y) in metres: side_x uniform over the values of its range that admit a
        side_y within the aspect ratio, then side_y uniform over those it admits (two draws, always;
        a range of width 0 gives its value exactly)."""
        x = float(rng.uniform(*self._feasible_x()))
        y = float(rng.uniform(*self._feasible_y(x)))
        return x, y

    def nominal_sides(self) -> tuple[float, float]:
        """The midpoints of the side ranges (moved into the aspect ratio if they fall outside it)."""
        x = float(np.clip(sum(self.side_x_m) / 2, *self._feasible_x()))
        return x, float(np.clip(sum(self.side_y_m) / 2, *self._feasible_y(x)))


@dataclass(frozen=True)
class PhysicsConfig:
    timestep_s: float = 0.008             # REFERENCE.md: 8 ms keeps the layering, 10 ms does not
    solver_iterations: int = 50
    solver_tolerance: float = 1e-8
    max_vertex_speed_m_s: float = 20.0     # faster than this is an unstable simulation, not data
    table_half_extent_m: float = 1.0       # table top: a square this far around the table origin

    def __post_init__(self):
        _check_number(self.timestep_s, "timestep_s", 1e-4, 0.02)
        require(isinstance(self.solver_iterations, int) and not isinstance(self.solver_iterations, bool)
                and 1 <= self.solver_iterations <= 1000,
                f"solver_iterations must be an int in [1, 1000], got {self.solver_iterations!r}")
        _check_number(self.solver_tolerance, "solver_tolerance", 0.0, 1e-2)
        _check_number(self.max_vertex_speed_m_s, "max_vertex_speed_m_s", 0.1, 1e4)
        _check_number(self.table_half_extent_m, "table_half_extent_m", 0.05, 5.0)


@dataclass(frozen=True)
class GripperConfig:
    """The simulated PGE-50 and the pick-and-place primitive's motion (lift, carry, lower)."""

    grasp_radius_m: float = 0.015          # closing grasps the nearest vertex within this distance
    lift_height_m: float = 0.075           # SoftGym's primitive lifts to 0.075 m (REFERENCE.md)
    speed_m_s: float = 1.0                 # along the fold arc
    acceleration_m_s2: float = 8.0
    jerk_m_s3: float = 80.0
    release_clearance_m: float = 0.002     # the held vertex is let go this far above where it rests
    quiet_speed_m_s: float = 0.05          # settled: every vertex slower than this ...
    quiet_duration_s: float = 0.05         # ... for this long
    settle_max_s: float = 1.0              # settling gives up (the cloth is left as it is) after this

    def __post_init__(self):
        _check_number(self.grasp_radius_m, "grasp_radius_m", 1e-4, 0.2)
        _check_number(self.lift_height_m, "lift_height_m", 0.0, 1.0)
        _check_number(self.speed_m_s, "speed_m_s", 1e-3, 5.0)
        _check_number(self.acceleration_m_s2, "acceleration_m_s2", 1e-2, 100.0)
        _check_number(self.jerk_m_s3, "jerk_m_s3", 1e-1, 1e4)
        _check_number(self.release_clearance_m, "release_clearance_m", 0.0, 0.1)
        _check_number(self.quiet_speed_m_s, "quiet_speed_m_s", 1e-5, 1.0)
        _check_number(self.quiet_duration_s, "quiet_duration_s", 0.0, 1.0)
        _check_number(self.settle_max_s, "settle_max_s", 0.0, 10.0)


@dataclass(frozen=True)
class SensorConfig:
    """The simulated Kinect's randomisation, drawn per reset by :class:`sim_bridge.cell.SimCell`."""

    depth_sigma_mm: tuple[float, float] | None = (1.0, 3.0)  # depth noise sigma; None: camera.yaml's

    def __post_init__(self):
        if isinstance(self.depth_sigma_mm, list):  # YAML's list (the Optional hint is not converted)
            object.__setattr__(self, "depth_sigma_mm", tuple(self.depth_sigma_mm))
        if self.depth_sigma_mm is not None:
            _check_range(self.depth_sigma_mm, "depth_sigma_mm", 0.0, 50.0)


@dataclass(frozen=True)
class TrialConfig:
    """What evaluation-like runs (:func:`sim_bridge.oracle.sim_config_for`: ``defnet eval``'s trials
    and goal states, ``sim-fold``, the demo, the ``sim_cloth`` node) use instead of the cloth's
    ranges, which ``defnet generate`` draws in full (:func:`sim_bridge.cell.trial_config`). The
    evaluation folds one towel size at a time (config/sim.yaml: the paper's 0.30 m square)."""

    side_x_m: float | None = None          # the trials' towel side along +x; None: drawn from cloth's range
    side_y_m: float | None = None          # along +y; None: drawn from cloth's range
    start_yaw_rad: float | None = None     # the trials' start yaw range [-a, a]; None: cloth's

    def __post_init__(self):
        for name in ("side_x_m", "side_y_m"):
            if getattr(self, name) is not None:
                _check_number(getattr(self, name), name, 0.02, 2.0)
        if self.start_yaw_rad is not None:
            _check_number(self.start_yaw_rad, "start_yaw_rad", 0.0, math.pi)


@dataclass(frozen=True)
class SimConfig:
    """config/sim.yaml: the towel, the sensor's randomisation, the trials' share of it, the physics
    and the gripper."""

    cloth: ClothConfig = field(default_factory=ClothConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    trials: TrialConfig = field(default_factory=TrialConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    gripper: GripperConfig = field(default_factory=GripperConfig)

    @classmethod
    def load(cls, path="sim.yaml") -> "SimConfig":
        return load_config(cls, path)


@dataclass(frozen=True)
class PickPlaceResult:
    """What one :meth:`ClothSim.pick_and_place` did."""

    grasped_vertex: int
    sim_seconds: float          # simulated time the primitive took (holding and settling)
    steps: int                  # physics steps taken
    max_displacement_m: float   # largest particle displacement between start and end
    settled: bool               # the cloth became quiet before settle_max_s


def _finite_vector(value, size: int, name: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise SimInputError(f"{name} must be {size} finite numbers, got {value!r}") from None
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise SimInputError(f"{name} must be {size} finite numbers, got {value!r}")
    return array


class ClothSim:
    """The towel on the table plus the simulated gripper, in ``base_link``.

    ``camera`` is ``(position_in_base, quat_wxyz)`` of an optional camera named ``kinect`` (MuJoCo
    camera convention: looking along its -z, +y up in the image) with vertical field of view
    ``camera_fovy_deg``.
    """

    CAMERA_NAME = "kinect"

    def __init__(self, config: SimConfig | None = None, workspace: WorkspaceConfig | None = None,
                 camera: tuple | None = None, camera_fovy_deg: float = 60.0, seed: int = 0):
        self.config = config if config is not None else SimConfig.load()
        self.workspace = workspace if workspace is not None else WorkspaceConfig.load()
        cloth = self.config.cloth
        reach = math.hypot(cloth.side_x_m[1], cloth.side_y_m[1]) / 2 + math.sqrt(2) * cloth.start_offset_m
        require(reach <= self.config.physics.table_half_extent_m,
                f"the towel (reaching {reach:.3f} m from the table origin) must fit on the table "
                f"(table_half_extent_m {self.config.physics.table_half_extent_m!r})")
        self._camera = camera
        self._camera_fovy_deg = camera_fovy_deg
        self.side_m: tuple[float, float] | None = None  # the compiled towel's (side_x, side_y)
        self.builds = 0                                 # scenes compiled so far (1 + the rebuilds)
        self.grasped_vertex: int | None = None
        self.model: mujoco.MjModel | None = None
        self.reset(seed)

    def _build(self, side_m: tuple[float, float]) -> None:
        """Compile the scene with a ``side_m`` towel (replaces ``model`` and ``data``: anything bound to
        the old ones, such as a renderer, must be made again)."""
        cloth = self.config.cloth
        self.model = mujoco.MjModel.from_xml_string(self._scene_xml(self._camera, self._camera_fovy_deg, side_m))
        self.data = mujoco.MjData(self.model)
        flex = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_FLEX, "cloth")
        first = self.model.flex_vertadr[flex]
        self._vertices = slice(first, first + self.model.flex_vertnum[flex])
        vertex_bodies = self.model.flex_vertbodyid[self._vertices]
        self._flex = flex
        self._vertex_bodies = vertex_bodies.copy()
        self._vertex_qpos = self.model.jnt_qposadr[self.model.body_jntadr[vertex_bodies]]
        # each vertex body has three slide joints along base_link x, y, z: qpos is its displacement
        self._vertex_dofs = self.model.jnt_dofadr[self.model.body_jntadr[vertex_bodies]][:, None] + np.arange(3)
        self._table_geom = self.model.geom("table").id
        self._grasp_eq = self.model.equality("grasp").id
        self._mocap = self.model.body_mocapid[self.model.body("gripper").id]
        self._bad_state_warnings = [int(w) for w in (mujoco.mjtWarning.mjWARN_BADQPOS,
                                                     mujoco.mjtWarning.mjWARN_BADQVEL,
                                                     mujoco.mjtWarning.mjWARN_BADQACC)]
        # the compiled towel lies flat and unrotated on the table origin; its vertex positions in the
        # towel's own frame give the material coordinates (the same grid whatever the size) and,
        # posed, every start state.
        nominal_xy = self.model.body_pos[vertex_bodies][:, :2]
        low, high = nominal_xy.min(axis=0), nominal_xy.max(axis=0)
        self._material = (nominal_xy - low) / (high - low)
        self.model.dof_damping[self._vertex_dofs] = cloth.air_drag
        self.side_m = side_m
        self.builds += 1

    # --- scene ----------------------------------------------------------------------------------
    def _scene_xml(self, camera, fovy_deg: float, side_m: tuple[float, float]) -> str:
        cloth, physics, ws = self.config.cloth, self.config.physics, self.workspace
        table_top = ws.table_to_base([0.0, 0.0, 0.0])
        table_quat = Rotation.from_euler("z", ws.table_yaw_in_base).as_quat(scalar_first=True)
        # the towel is compiled unrotated at the table origin; reset() poses it on the table.
        towel_pos = ws.table_to_base([0.0, 0.0, cloth.particle_radius_m])
        points, elements = _union_jack_grid(cloth, *side_m)
        camera_xml = ""
        if camera is not None:
            position, quat = camera
            position = _finite_vector(position, 3, "camera position")
            quat = _finite_vector(quat, 4, "camera quat_wxyz")
            if np.linalg.norm(quat) < 1e-9:
                raise SimInputError(f"camera quat_wxyz must not be zero, got {camera[1]!r}")
            _check_input_number(fovy_deg, "camera_fovy_deg", 1.0, 179.0)
            camera_xml = (f'<camera name="{self.CAMERA_NAME}" pos="{_xyz(position)}" '
                          f'quat="{_xyz(quat / np.linalg.norm(quat))}" fovy="{fovy_deg!r}"/>')
        mid = sum(cloth.mass_kg) / 2
        # MuJoCo scales a soft constraint by the effective mass, which for a vertex of a 0.1 kg towel
        # is tiny: with the default solimp (0.9 0.95) edges stretched by up to 80 % and the held
        # vertex lagged the gripper by 3 cm while dragging a flap. Near-hard edges and grasp
        # (impedance 0.99-0.999, time constant two timesteps, MuJoCo's stability limit) keep the
        # towel inextensible and the fold where it was put.
        stiff_solref = f"{2 * physics.timestep_s!r} 1"
        stiff_solimp = "0.99 0.999 0.001"
        return f"""
<mujoco model="defnet_cloth_cell">
  <option timestep="{physics.timestep_s!r}" integrator="implicitfast" solver="Newton"
          iterations="{physics.solver_iterations}" tolerance="{physics.solver_tolerance!r}"/>
  <visual><global offwidth="1920" offheight="1080"/></visual>
  <worldbody>
    <light name="top" pos="{_xyz(ws.table_to_base([0, 0, 2.0]))}" dir="0 0 -1" directional="true"/>
    <geom name="table" type="plane" pos="{_xyz(table_top)}" quat="{_xyz(table_quat)}"
          size="{physics.table_half_extent_m!r} {physics.table_half_extent_m!r} 0.05" rgba="0.55 0.5 0.45 1"/>
    <body name="gripper" mocap="true" pos="{_xyz(ws.table_to_base([0, 0, 0.3]))}"/>
    {camera_xml}
    <flexcomp name="cloth" type="direct" dim="2" point="{_xyz(points.ravel())}"
              element="{' '.join(map(str, elements.ravel()))}" pos="{_xyz(towel_pos)}"
              radius="{cloth.particle_radius_m!r}" mass="{mid!r}" rgba="{_xyz(cloth.rgba)}" group="0">
      <edge equality="true" solref="{stiff_solref}" solimp="{stiff_solimp}"/>
      <contact selfcollide="auto" condim="3"/>
    </flexcomp>
  </worldbody>
  <equality>
    <connect name="grasp" body1="gripper" body2="cloth_0" anchor="0 0 0" active="false"
             solref="{stiff_solref}" solimp="{stiff_solimp}"/>
  </equality>
</mujoco>"""

    # --- state ----------------------------------------------------------------------------------
    def reset(self, seed: int) -> None:
        """Put a flat towel on the table in a size, start pose and material drawn from ``seed``; settle it.

        The towel's size is compiled into the model: a drawn size other than the compiled one
        rebuilds the scene (``model`` and ``data`` are new objects afterwards, ``builds`` counts
        them); the same size reuses it. Either way the same seed gives bit-identical particles
        (nothing of the previous episode survives).
        """
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
            raise SimInputError(f"seed must be a non-negative int, got {seed!r}")
        cloth = self.config.cloth
        rng = np.random.default_rng(int(seed))
        self.start_offset_xy = rng.uniform(-cloth.start_offset_m, cloth.start_offset_m, size=2)
        self.start_yaw = float(rng.uniform(-cloth.start_yaw_rad, cloth.start_yaw_rad))
        self.mass_kg = float(rng.uniform(*cloth.mass_kg))
        self.friction = float(rng.uniform(*cloth.friction))
        self.edge_damping = float(rng.uniform(*cloth.edge_damping))
        # drawn last, so a fixed-size towel draws its pose and material as before sizes were drawn
        sides = cloth.draw_sides(rng)
        if sides != self.side_m:
            self._build(sides)
        model = self.model

        model.body_mass[self._vertex_bodies] = self.mass_kg / len(self._vertex_bodies)
        # contacts take the larger friction of the two sides: give table and towel the same one
        model.flex_friction[self._flex, 0] = self.friction
        model.geom_friction[self._table_geom, 0] = self.friction
        model.flex_edgedamping[self._flex] = self.edge_damping
        mujoco.mj_setConst(model, self.data)  # mass-dependent constants (constraint scaling)

        mujoco.mj_resetData(model, self.data)
        self.grasped_vertex = None
        self.data.eq_active[self._grasp_eq] = 0
        start = self.workspace.table_to_base(self._start_pose_table(self._material))
        qpos = start - model.body_pos[self._vertex_bodies]
        self.data.qpos[self._vertex_qpos[:, None] + np.arange(3)] = qpos
        self.data.mocap_pos[self._mocap] = self.workspace.table_to_base([0.0, 0.0, 0.3])
        mujoco.mj_forward(model, self.data)
        self.settle()

    def _start_pose_table(self, st: np.ndarray) -> np.ndarray:
        """(N, 2) material coordinates -> (N, 3) table-frame points of the flat towel in its start pose."""
        half = np.array(self.side_m) / 2
        local = np.asarray(st, dtype=np.float64) * (2 * half) - half
        c, s = math.cos(self.start_yaw), math.sin(self.start_yaw)
        xy = local @ np.array([[c, s], [-s, c]]) + self.start_offset_xy
        z = np.full(xy.shape[:-1] + (1,), self.config.cloth.particle_radius_m)
        return np.concatenate([xy, z], axis=-1)

    def start_pose_xy(self, st) -> np.ndarray:
        """Table-frame xy of material point(s) ``st`` (..., 2) in [0, 1]^2 in the flat start pose."""
        st = np.asarray(st, dtype=np.float64)
        if st.shape[-1:] != (2,) or not np.all(np.isfinite(st)):
            raise SimInputError(f"st must be (..., 2) finite material coordinates, got {st!r}")
        return self._start_pose_table(st)[..., :2]

    def particles(self) -> np.ndarray:
        """(N, 3) vertex positions in base_link (a copy)."""
        return self.data.flexvert_xpos[self._vertices].copy()

    def particles_table(self) -> np.ndarray:
        """(N, 3) vertex positions in the table frame."""
        return self.workspace.base_to_table(self.particles())

    def material_coords(self) -> np.ndarray:
        """(N, 2) coordinates (s, t) in [0, 1]^2 of each vertex in the flat towel (s along its x side)."""
        return self._material.copy()

    @property
    def side_x_m(self) -> float:
        """The current towel's side along s (table +x in the start pose), drawn at the last reset."""
        return self.side_m[0]

    @property
    def side_y_m(self) -> float:
        return self.side_m[1]

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(vertices along s, vertices along t); vertex index = i_s * vertices_t + i_t."""
        return self.config.cloth.grid_shape

    @property
    def sim_time(self) -> float:
        return float(self.data.time)

    @property
    def timestep(self) -> float:
        return float(self.model.opt.timestep)

    # --- stepping -------------------------------------------------------------------------------
    def _vertex_speeds(self) -> np.ndarray:
        return np.linalg.norm(self.data.qvel[self._vertex_dofs], axis=1)

    def step(self, n_steps: int = 1) -> None:
        """Advance the physics by ``n_steps`` timesteps.

        Every step is checked: a NaN state or a vertex faster than max_vertex_speed_m_s raises
        :class:`SimulationUnstable` (the state is then garbage: :meth:`reset` before going on).
        """
        if not isinstance(n_steps, (int, np.integer)) or isinstance(n_steps, bool) or n_steps < 0:
            raise SimInputError(f"n_steps must be a non-negative int, got {n_steps!r}")
        for _ in range(int(n_steps)):
            self._step_once()

    def _step_once(self) -> float:
        """One checked mj_step; returns the largest vertex speed after it."""
        bad_before = [self.data.warning[w].number for w in self._bad_state_warnings]
        time_before, speed_before = self.sim_time, float(np.max(self._vertex_speeds()))
        mujoco.mj_step(self.model, self.data)
        # MuJoCo resets the state itself on a NaN / huge position, velocity or acceleration: that
        # reset must not pass as data
        if [self.data.warning[w].number for w in self._bad_state_warnings] != bad_before:
            raise SimulationUnstable(
                f"cloth unstable at sim time {time_before:.3f} s: MuJoCo found a NaN or huge position, "
                f"velocity or acceleration and reset the state (max vertex speed before: {speed_before!r} m/s)")
        speed = float(np.max(self._vertex_speeds()))
        if not math.isfinite(speed) or speed > self.config.physics.max_vertex_speed_m_s \
                or not np.all(np.isfinite(self.data.qpos)):
            raise SimulationUnstable(
                f"cloth unstable at sim time {self.sim_time:.3f} s: max vertex speed {speed!r} m/s "
                f"(bound {self.config.physics.max_vertex_speed_m_s} m/s)")
        return speed

    def advance(self, seconds: float) -> int:
        """Simulate ``seconds`` (rounded to whole timesteps); returns the number of steps."""
        _check_input_number(seconds, "seconds", 0.0, 3600.0)
        n = int(round(seconds / self.timestep))
        self.step(n)
        return n

    def settle(self) -> tuple[int, bool]:
        """Step until every vertex has been slower than quiet_speed_m_s for quiet_duration_s, at most
        settle_max_s. Returns (steps, whether it became quiet)."""
        gripper = self.config.gripper
        quiet_needed = max(1, int(round(gripper.quiet_duration_s / self.timestep)))
        max_steps = int(round(gripper.settle_max_s / self.timestep))
        quiet = 0
        for steps in range(1, max_steps + 1):
            quiet = quiet + 1 if self._step_once() < gripper.quiet_speed_m_s else 0
            if quiet >= quiet_needed:
                return steps, True
        return max_steps, False

    # --- gripper (streaming) ----------------------------------------------------------------------
    def set_gripper_pose(self, pos_base) -> None:
        """Put the TCP (fingertip centre) at ``pos_base`` in base_link; a held vertex follows it."""
        self.data.mocap_pos[self._mocap] = _finite_vector(pos_base, 3, "gripper TCP position")

    def gripper_pose(self) -> np.ndarray:
        return self.data.mocap_pos[self._mocap].copy()

    def close_gripper(self) -> int | None:
        """Close: grasp the vertex nearest the fingertip if it lies within grasp_radius_m.

        Returns the grasped vertex index, or None when no vertex is in reach (nothing is held).
        """
        if self.grasped_vertex is not None:
            return self.grasped_vertex
        distance = np.linalg.norm(self.particles() - self.gripper_pose(), axis=1)
        nearest = int(np.argmin(distance))
        if distance[nearest] > self.config.gripper.grasp_radius_m:
            return None
        # the connect's anchors are the mocap origin and the vertex body origin (REFERENCE.md)
        self.model.eq_obj2id[self._grasp_eq] = self._vertex_bodies[nearest]
        self.model.eq_data[self._grasp_eq, :6] = 0.0
        self.data.eq_active[self._grasp_eq] = 1
        self.grasped_vertex = nearest
        return nearest

    def open_gripper(self) -> None:
        self.data.eq_active[self._grasp_eq] = 0
        self.grasped_vertex = None

    # --- pick and place (data generation) -------------------------------------------------------
    def surface_height(self, xy_table, radius: float) -> float | None:
        """Table-frame z of the highest vertex within ``radius`` of ``xy_table`` in xy, or None."""
        particles = self.particles_table()
        near = np.linalg.norm(particles[:, :2] - xy_table, axis=1) <= radius
        return float(particles[near, 2].max()) if np.any(near) else None

    def pick_and_place(self, pick_xy, place_xy, lift_height: float | None = None,
                       speed: float | None = None) -> PickPlaceResult:
        """Grasp the top vertex at table-frame ``pick_xy``, carry it to ``place_xy``, release, settle.

        Built on the streaming interface: the TCP goes to the cloth surface at the pick point and
        closes (the vertex nearest the fingertip); lift, carry and lower are one jerk-limited move
        along :func:`~defnet_core.robot.trajectory.fold_arc` (``lift_height`` high, at most ``speed``), with the held vertex let go
        one layer above the cloth at the place point (or on the table); then the cloth settles until
        it is quiet. The empty gripper's moves to and from the cloth are not simulated: it has no
        geometry and the cloth is at rest, so stepping them would change nothing.
        """
        gripper, cloth = self.config.gripper, self.config.cloth
        if self.grasped_vertex is not None:
            raise SimInputError(f"the gripper already holds vertex {self.grasped_vertex}: open it before a pick-and-place")
        pick = _finite_vector(pick_xy, 2, "pick_xy")
        place = _finite_vector(place_xy, 2, "place_xy")
        for name, point in (("pick_xy", pick), ("place_xy", place)):
            if not self.workspace.contains_table_xy(point):
                raise OutsideWorkspace(f"{name} {point.tolist()} lies outside the workspace ROI "
                                       f"(|x|, |y| <= {self.workspace.roi_side_m / 2} m in the table frame)")
        lift = gripper.lift_height_m if lift_height is None else _check_input_number(lift_height, "lift_height", 0.0, 1.0)
        speed = gripper.speed_m_s if speed is None else _check_input_number(speed, "speed", 1e-3, 5.0)

        pick_z = self.surface_height(pick, gripper.grasp_radius_m)
        if pick_z is None:
            raise PickOutsideCloth(f"pick_xy {pick.tolist()}: no cloth vertex within the grasp radius "
                                   f"{gripper.grasp_radius_m} m")
        below_place = self.surface_height(place, gripper.grasp_radius_m)
        # the held vertex comes to rest one layer above the cloth at the place point, or on the table
        place_z = (cloth.particle_radius_m if below_place is None else below_place + cloth.layer_height_m)
        place_z += gripper.release_clearance_m

        before = self.particles()
        start_time = self.sim_time
        self.set_gripper_pose(self.workspace.table_to_base([pick[0], pick[1], pick_z]))
        vertex = self.close_gripper()
        if vertex is None:   # cannot happen after the surface check; never fold with an empty gripper
            raise PickOutsideCloth(f"pick_xy {pick.tolist()}: closing the gripper grasped nothing")
        # the arc at most half the pick-place distance high (fold_arc says why)
        height = min(lift, float(np.linalg.norm(place - pick)) / 2)
        path = fold_arc(np.array([*pick, pick_z]), np.array([*place, place_z]), height, samples=256)
        carry = _sample_path(path, speed, gripper, self.timestep)
        for point in carry:
            self.set_gripper_pose(self.workspace.table_to_base(point))
            self._step_once()
        self.open_gripper()
        settle_steps, settled = self.settle()
        steps = len(carry) + settle_steps

        displacement = np.linalg.norm(self.particles() - before, axis=1)
        return PickPlaceResult(grasped_vertex=vertex, sim_seconds=self.sim_time - start_time, steps=steps,
                               max_displacement_m=float(displacement.max()), settled=settled)


def _union_jack_grid(cloth: ClothConfig, side_x: float, side_y: float) -> tuple[np.ndarray, np.ndarray]:
    """The ``side_x`` x ``side_y`` towel's vertices (N, 3), centred, and triangles (M, 3): a grid whose
    cells are split along alternating diagonals. Vertex index = i_s * vertices_y + i_t.

    ``flexcomp type="grid"`` splits every cell along the same diagonal; its inextensible triangles can
    then fold flat only along creases of that direction, and a fold across them (e.g. the (0, 0)
    corner onto the centre) springs back on a coarse grid. With alternating diagonals both diagonal
    directions, as well as both axes, run along triangle edges.
    """
    nx, ny = cloth.vertices_x, cloth.vertices_y
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    points = np.stack([i.ravel() / (nx - 1) - 0.5, j.ravel() / (ny - 1) - 0.5, np.zeros(nx * ny)], axis=1)
    points[:, :2] *= [side_x, side_y]
    elements = []
    for a in range(nx - 1):
        for b in range(ny - 1):
            low_left, low_right = a * ny + b, (a + 1) * ny + b
            up_left, up_right = low_left + 1, low_right + 1
            if (a + b) % 2 == 0:   # counter-clockwise triangles either side of the diagonal
                elements += [(low_left, low_right, up_right), (low_left, up_right, up_left)]
            else:
                elements += [(low_left, low_right, up_left), (low_right, up_right, up_left)]
    return points, np.array(elements)


def _sample_path(path: np.ndarray, speed: float, gripper: GripperConfig, dt: float) -> np.ndarray:
    """Points of ``path`` (M, 3) at each timestep of a jerk-limited rest-to-rest move along its arc
    length (ruckig, 1-D), the last one the path's end."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    if arc[-1] <= 0.0:
        return path[-1:]
    request = InputParameter(1)
    request.current_position, request.target_position = [0.0], [float(arc[-1])]
    request.max_velocity = [speed]
    request.max_acceleration = [gripper.acceleration_m_s2]
    request.max_jerk = [gripper.jerk_m_s3]
    trajectory = Trajectory(1)
    if Ruckig(1).calculate(request, trajectory) != Result.Working:
        raise SimInputError(f"no motion profile for a {arc[-1]!r} m path at speed {speed!r} m/s")
    n = max(1, math.ceil(trajectory.duration / dt))
    times = np.minimum(np.arange(1, n + 1) * dt, trajectory.duration)
    travelled = np.array([trajectory.at_time(t)[0][0] for t in times])
    return np.stack([np.interp(travelled, arc, path[:, k]) for k in range(3)], axis=1)


def _check_input_number(value, name: str, lowest: float, highest: float) -> float:
    if not isinstance(value, (int, float, np.floating, np.integer)) or isinstance(value, bool) \
            or not math.isfinite(value) or not lowest <= value <= highest:
        raise SimInputError(f"{name} must be a number in [{lowest}, {highest}], got {value!r}")
    return float(value)


def _xyz(values) -> str:
    return " ".join(repr(float(v)) for v in values)
