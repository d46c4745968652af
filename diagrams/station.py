"""The station: the arm, the soft tactile module, the surface and the sensors as one Diagram.

``make_station(scenario)`` follows the station pattern of Drake's ``hardware_sim`` example and
the ``manipulation`` package's ``MakeHardwareStation``: the exported port names are the contract
(docs/ARCHITECTURE.md), so the survey diagram connects to names and runs unchanged against the
simulation (``hardware=False``) or the real arm (``hardware=True``).

Inputs:
- ``arm_position_command`` (4,): joint1..joint4 Goal Position [rad].
Outputs:
- ``arm_position_measured`` (4,): Present Position [rad], 4096 ticks/turn, at the bus period.
- ``imu_accel_S`` (3,): specific force in S [m/s^2] (+g along z_S at rest, pad face down).
- ``imu_gyro_S`` (3,): w_WS_S [rad/s].
- ``imu_mag_S`` (3,): magnetic field in S [uT].
- ``pressure_kPa`` (1,): barometer [kPa].
Sim-only outputs (``sim_`` prefix; for reports and metrics only):
- ``sim_contact_results``: the plant's ContactResults.
- ``sim_collisions``: tuple of ``palpate.systems.collision_log.Collision`` (every pair of
  geometries not of the pad that began touching, with its time and scoped names).
- ``sim_X_WS_true`` / ``sim_X_WF_true``: RigidTransform of S (the MARG) / F (face centre) in W.
- ``sim_pad_force_N`` (3,): total contact force on the pad, in W [N].
- ``sim_pad_compression_N`` (1,): its compressive component along z_S [N] (drives the barometer).
- ``sim_contact_point_W`` (3,): force-weighted centroid of the pad's contact patches in W [m]
  (NaN without contact): where to evaluate the truth surface's normal.
- ``sim_q_true`` (4,): true joint1..joint4 positions [rad]; ``sim_arm_state`` (8,): [q; v].
- ``sim_plant_state``: the whole plant's [q; v] (arm and module joints; poses of any frame
  follow from it with the ``plant`` subsystem: see :func:`frame_poses_from_states`).
- ``sim_q_desired`` (8,): the servo profile's desired [q_d; v_d].
- ``sim_accel_true_S`` / ``sim_gyro_true_S`` (3,): the sensors' noise-free inputs.
- ``sim_query_object``, ``sim_body_poses``: scene-graph query and the plant's body poses.

Subsystems are named ``plant`` and ``scene_graph`` (``diagram.GetSubsystemByName("plant")``).

Physics (docs/station.md): discrete plant (default dt 2 ms, "lagged" SAP-family contact,
hydroelastic with point-contact fallback). The pad is a compliant-hydroelastic Box (Shore 20A
polyurethane) against a rigid-hydroelastic surface mesh (never point contact against a concave
mesh: Drake would use its convex hull) and a rigid table box. The arm's joints and the module's
compliant joints (compression, two tilts) are Drake implicit PD actuators: stiff gains stay
stable where an explicit RevoluteSpring diverges.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from pydrake.common import MemoryFile
from pydrake.geometry import (AddCompliantHydroelasticProperties, AddContactMaterial,
                              AddRigidHydroelasticProperties, Box, InMemoryMesh, Mesh,
                              MeshcatVisualizer, MeshcatVisualizerParams, ProximityProperties,
                              Rgba, Role, RoleAssign)
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (AddMultibodyPlant, CoulombFriction,
                                     MultibodyPlantConfig)
from pydrake.multibody.tree import PdControllerGains
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource
from pydrake.systems.sensors import Accelerometer, Gyroscope

from palpate.diagrams.contract import IMU_PORTS, check_station
from palpate.diagrams.scenario import Scenario
from palpate.diagrams.scenario_check import validate
from palpate.errors import PalpateError, input_error
from palpate.mesh_io import obj_text as text
from palpate.models import surfaces
from palpate.models import (FACE_FRAME, JOINT_NAMES, MODULE_JOINTS, MODULE_MODEL_NAME,
                            PAD_BODY, PAD_COLLISION, Q_LOWER, Q_UPPER, SENSOR_FRAME, add_arm,
                            add_tactile_module)
from palpate.systems.collision_log import CollisionLog
from palpate.systems.sensors import (STREAM_ACCEL, STREAM_GYRO, STREAM_MAG, Barometer,
                                     BarometerModel, Marg, PadForce, SensorPose,
                                     ThreeAxisModel, earth_field_W)
from palpate.systems.servo import DynamixelProfile, PresentPosition, profile_limits


def make_station(scenario: Scenario, hardware: bool = False, meshcat=None, *,
                 sensor_stage=None, obstacles=()) -> Diagram:
    """The station Diagram for ``scenario`` (see the module docstring for its ports).

    ``hardware=True`` returns the real arm's station from
    ``palpate.diagrams.hardware_station.make_hardware_station(scenario)``, with the same
    contract ports. ``meshcat``: a pydrake Meshcat to draw the simulated station in.
    ``sensor_stage(builder, ports) -> dict``: optional (simulation only); called with the
    builder and a dict of the raw sensor output ports (``imu_accel_S``, ``imu_gyro_S``,
    ``imu_mag_S``, ``pressure_kPa``) and the ``sim_*`` truth ports; it may add systems and
    return output ports that replace some of the four sensor ports when exported.
    ``obstacles``: :class:`Obstacle` boxes welded to the world (simulation only: objects in the
    arm's way, e.g. for scripted-collision tests); their contacts are collisions like any other
    non-pad contact (``sim_collisions``).
    """
    if hardware and obstacles:
        raise input_error(f"{len(obstacles)} obstacle(s) given for the hardware station",
                          where="make_station(obstacles=...)",
                          fix="obstacles are simulated objects: pass them with hardware=False")
    if hardware:
        try:
            # Kept inside: an optional layer (its serial and SDK dependencies); without it the
            # simulation still runs and this says why the hardware cannot.
            from palpate.diagrams.hardware_station import make_hardware_station
        except ImportError as exc:
            raise PalpateError(
                "make_station(hardware=True): the hardware station is not available "
                f"(palpate.diagrams.hardware_station: {exc}); run the simulation "
                "(hardware=False) or install the hardware layer") from None
        return make_hardware_station(scenario)
    validate(scenario, where="scenario")
    return _make_sim_station(scenario, meshcat=meshcat, sensor_stage=sensor_stage,
                             obstacles=tuple(obstacles))


@dataclasses.dataclass(frozen=True)
class Obstacle:
    """A rigid box welded to the world: ``name`` (its geometry's name), ``size`` (x, y, z) [m]
    and its centre ``p_WO`` in W [m], axes along W's."""

    name: str
    size: tuple
    p_WO: tuple

    def __post_init__(self):
        size, p = np.asarray(self.size, float), np.asarray(self.p_WO, float)
        if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
            raise input_error(f"size is {self.size!r}", where=f"obstacle {self.name}",
                              fix="give 3 positive lengths [m]")
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise input_error(f"p_WO is {self.p_WO!r}", where=f"obstacle {self.name}",
                              fix="give the box centre as 3 finite numbers x, y, z in W [m]")


# ------------------------------------------------------------------------------------------
# Building blocks, one concern each.

def surface_from_config(cfg, region=None):
    """The truth Surface (palpate.models.surfaces) a SurfaceConfig names, placed in W.

    A user mesh (``cfg.mesh``: OBJ, STL or PLY) is placed exactly as the keys say: scaled by
    ``mesh_scale``, rotated by ``mesh_rpy_deg``, its origin at ``mesh_xyz`` (default (0, 0, 0):
    a mesh in base-frame metres stays where it is). Only with ``cfg.centre`` given is it laid
    on the table with its bounding box centred there (an explicit opt-in). ``region`` (x0, y0,
    x1, y1) [m], the survey's, is then its metrics window (not checked: probes that fall off
    the object are warned about by ``palpate.app.preflight.mesh_placement``, not refused)."""
    if cfg.mesh:
        if not Path(cfg.mesh).is_file():
            raise input_error(f"mesh file {cfg.mesh!r} does not exist", where="surface.mesh",
                              fix="give the path of an OBJ, STL or PLY mesh file")
        options = {"scale": cfg.mesh_scale, "rpy_deg": tuple(cfg.mesh_rpy_deg)}
        if region is not None:
            options.update(window=tuple(region), check_window=False)
        if cfg.centre and not cfg.mesh_xyz:
            return surfaces.MeshSurface(cfg.mesh, centre=tuple(cfg.centre), **options)
        xyz = tuple(cfg.mesh_xyz) if cfg.mesh_xyz else (0.0, 0.0, 0.0)
        return surfaces.MeshSurface.from_file(cfg.mesh, xyz=xyz, **options)
    kwargs = dict(cfg.params)
    if cfg.centre:
        kwargs["centre"] = tuple(cfg.centre)
    if cfg.size:
        kwargs["size"] = tuple(cfg.size)
    if cfg.axis:
        kwargs["axis"] = cfg.axis
    return surfaces.get_surface(cfg.name, **kwargs)


def mesh_resolution(surface, *, max_cells: int, facet_deg: float, samples: int = 81
                    ) -> tuple[int, int]:
    """Cells (nx, ny) of a surface's top mesh: enough that a facet's normal stays within
    ``facet_deg`` of the analytic one, at most ``max_cells`` and at least 2 per side.

    A chord of length h across a curvature k turns the normal by up to k h / 2 at its ends,
    so h = 2 theta / k; k is the largest second derivative of z(x, y) over the region along
    each axis, from finite differences of the analytic gradient on a ``samples``^2 grid.
    """
    x0, y0, x1, y1 = surface.region
    X, Y = surface.grid(samples, samples)
    zx, zy = surface.gradient(X, Y)
    hx, hy = (x1 - x0) / (samples - 1), (y1 - y0) / (samples - 1)
    theta = np.radians(facet_deg)
    cells = []
    for size, _step, d_along, d_across in ((x1 - x0, hx, np.gradient(zx, hx, axis=1),
                                            np.gradient(zy, hx, axis=1)),
                                           (y1 - y0, hy, np.gradient(zy, hy, axis=0),
                                            np.gradient(zx, hy, axis=0))):
        k = float(np.nanmax(np.abs(d_along) + np.abs(d_across)))
        n = max_cells if not np.isfinite(k) else int(np.ceil(size * k / (2 * theta)))
        cells.append(int(min(max_cells, max(2, n))))
    return cells[0], cells[1]


def obj_text(vertices: np.ndarray, triangles: np.ndarray) -> str:
    """A triangle mesh as Wavefront OBJ text (1-based faces), in the vertices' units (the one
    mesh writer, :func:`palpate.mesh_io.obj_text`)."""
    return text(vertices, triangles)


def _rigid_props(static: float, dynamic: float) -> ProximityProperties:
    props = ProximityProperties()
    AddContactMaterial(friction=CoulombFriction(static, dynamic), properties=props)
    AddRigidHydroelasticProperties(properties=props)
    return props


def _add_surface(plant, scenario: Scenario, surface) -> None:
    """The truth surface as a rigid-hydroelastic mesh welded to the world, in W."""
    cfg = scenario.surface
    if hasattr(surface, "placed_mesh"):
        # A scanned object: the whole mesh as laid on the table (rigid hydroelastic needs no
        # closed mesh), so everything the arm could touch is there, not only the window.
        vertices, triangles = surface.placed_mesh()
    else:
        vertices, triangles = surface.mesh(mesh_resolution(
            surface, max_cells=cfg.mesh_cells, facet_deg=cfg.mesh_facet_deg))
    contents = MemoryFile(obj_text(vertices, triangles), ".obj", f"surface_{surface.name}")
    shape = Mesh(InMemoryMesh(mesh_file=contents))
    props = _rigid_props(cfg.static_friction, cfg.dynamic_friction)
    plant.RegisterCollisionGeometry(plant.world_body(), RigidTransform(), shape, "surface",
                                    props)
    plant.RegisterVisualGeometry(plant.world_body(), RigidTransform(), shape, "surface_visual",
                                 np.array([0.35, 0.55, 0.85, 1.0]))


def _add_table(plant, scenario: Scenario) -> None:
    """A rigid box whose top face is at z = table.top_z in W."""
    t = scenario.table
    if not t.enabled:
        return
    sx, sy, sz = t.size
    X_WT = RigidTransform([t.center_xy[0], t.center_xy[1], t.top_z - sz / 2.0])
    box = Box(sx, sy, sz)
    plant.RegisterCollisionGeometry(plant.world_body(), X_WT, box, "table",
                                    _rigid_props(0.6, 0.5))
    plant.RegisterVisualGeometry(plant.world_body(), X_WT, box, "table_visual",
                                 np.array([0.55, 0.45, 0.35, 1.0]))


def _make_pad_compliant(plant, scene_graph, module, scenario: Scenario) -> list:
    """Give the pad's collision box compliant-hydroelastic properties (Shore 20A)."""
    m = scenario.module
    pad = plant.GetBodyByName(PAD_BODY, module)
    ids = list(plant.GetCollisionGeometriesForBody(pad))
    inspector = scene_graph.model_inspector()
    for gid in ids:
        if inspector.GetName(gid).split("::")[-1] != PAD_COLLISION:
            continue
        props = ProximityProperties()
        AddContactMaterial(dissipation=m.dissipation_s_per_m,
                           friction=CoulombFriction(m.static_friction, m.dynamic_friction),
                           properties=props)
        AddCompliantHydroelasticProperties(resolution_hint=m.resolution_hint_m,
                                           hydroelastic_modulus=m.hydroelastic_modulus_Pa,
                                           properties=props)
        scene_graph.AssignRole(plant.get_source_id(), gid, props, RoleAssign.kReplace)
    return ids


ARM_HYDROELASTIC_MODULUS_PA = 1.0e8
"""Hydroelastic modulus given to every arm, gripper and module-mount collision box [Pa]: stiff
(far above the pad's 7e5) so a link that meets the object stops on it within a fraction
of a millimetre, yet compliant so it meets the object's own mesh (a rigid geometry without
hydroelastic properties falls back to point contact, which uses the mesh's convex hull: a roof
over any concave top). docs/station.md has the measured cost."""
ARM_DISSIPATION_S_PER_M = 1.0
"""Hunt-Crossley dissipation of those boxes [s/m]."""


def _make_arm_compliant(plant, scene_graph, instances, skip) -> list:
    """Give every collision geometry of the model ``instances`` except ``skip`` (the pad's)
    stiff compliant-hydroelastic properties, so each is in contact with the object's real
    mesh, never its convex hull. Returns the geometry ids changed."""
    changed = []
    skip = set(skip)
    for instance in instances:
        for index in plant.GetBodyIndices(instance):
            for gid in plant.GetCollisionGeometriesForBody(plant.get_body(index)):
                if gid in skip:
                    continue
                props = ProximityProperties()
                AddContactMaterial(dissipation=ARM_DISSIPATION_S_PER_M,
                                   friction=CoulombFriction(0.5, 0.4), properties=props)
                AddCompliantHydroelasticProperties(
                    resolution_hint=0.01, hydroelastic_modulus=ARM_HYDROELASTIC_MODULUS_PA,
                    properties=props)
                scene_graph.AssignRole(plant.get_source_id(), gid, props, RoleAssign.kReplace)
                changed.append(gid)
    return changed


def _set_gains(plant, instance, names, kp, kd, effort=None) -> None:
    """Implicit PD gains on the actuators ``names`` (set before Finalize, by name: the model's
    actuator indices are empty before Finalize)."""
    for i, name in enumerate(names):
        actuator = plant.GetJointActuatorByName(name, instance)
        actuator.set_controller_gains(PdControllerGains(p=float(np.ravel(kp)[i % np.size(kp)]),
                                                        d=float(np.ravel(kd)[i % np.size(kd)])))
        if effort is not None:
            actuator.set_effort_limit(float(effort))


class _Select(LeafSystem):
    """y = u[start:start+size] (a tiny selector: the first n of the arm state is q)."""

    def __init__(self, n_in: int, start: int, size: int):
        super().__init__()
        self._u = self.DeclareVectorInputPort("u", n_in)
        self.DeclareVectorOutputPort(
            "y", size, lambda c, o: o.SetFromVector(self._u.Eval(c)[start:start + size]),
            prerequisites_of_calc={self.input_port_ticket(self._u.get_index())})


def _add_obstacles(plant, obstacles) -> None:
    """Each :class:`Obstacle` as a rigid-hydroelastic box welded to the world (friction as the
    table's)."""
    for o in obstacles:
        X_WO = RigidTransform(np.asarray(o.p_WO, float))
        box = Box(*(float(v) for v in o.size))
        plant.RegisterCollisionGeometry(plant.world_body(), X_WO, box, o.name,
                                        _rigid_props(0.6, 0.5))
        plant.RegisterVisualGeometry(plant.world_body(), X_WO, box, f"{o.name}_visual",
                                     np.array([0.8, 0.3, 0.3, 1.0]))


def _make_sim_station(scenario: Scenario, *, meshcat=None, sensor_stage=None,
                      obstacles=()) -> Diagram:
    builder = DiagramBuilder()
    plant_config = MultibodyPlantConfig(**{f.name: getattr(scenario.plant, f.name)
                                           for f in MultibodyPlantConfig.__fields__})
    plant, scene_graph = AddMultibodyPlant(plant_config, builder)
    plant.set_name("plant")
    scene_graph.set_name("scene_graph")
    parser = Parser(plant, scene_graph)
    arm = add_arm(plant, parser)
    module = add_tactile_module(plant, parser, arm=arm)

    # The surface and the table (rigid hydroelastic), the pad (compliant hydroelastic).
    surface = surface_from_config(scenario.surface, scenario.survey.region)
    _add_surface(plant, scenario, surface)
    _add_table(plant, scenario)
    _add_obstacles(plant, obstacles)
    pad_geometries = _make_pad_compliant(plant, scene_graph, module, scenario)
    _make_arm_compliant(plant, scene_graph, (arm, module), skip=pad_geometries)

    # Servos and the module's compliance: implicit PD actuators, gains before Finalize.
    s = scenario.servo
    _set_gains(plant, arm, JOINT_NAMES, s.kp_Nm_per_rad, s.kd_Nms_per_rad, s.torque_limit_Nm)
    m = scenario.module
    _set_gains(plant, module, MODULE_JOINTS,
               [m.compression_stiffness_N_per_m, m.tilt_stiffness_Nm_per_rad,
                m.tilt_stiffness_Nm_per_rad],
               [m.compression_damping_Ns_per_m, m.tilt_damping_Nms_per_rad,
                m.tilt_damping_Nms_per_rad])
    for name, q in zip(JOINT_NAMES, s.q0):
        plant.GetJointByName(name, arm).set_default_angle(float(q))
    plant.Finalize()
    for instance in (arm, module):
        for index in plant.GetJointActuatorIndices(instance):
            actuator = plant.get_joint_actuator(index)
            if not actuator.has_controller():
                raise RuntimeError(f"station: actuator {actuator.name()} has no PD controller "
                                   "after Finalize (gains were not applied)")

    # Servo position loop: Dynamixel profile -> PD desired state; module springs target 0.
    v_max, a_max = profile_limits(scenario.hardware.profile_velocity,
                                  scenario.hardware.profile_acceleration)
    period = scenario.hardware.control_period_s
    profile = builder.AddNamedSystem("servo_profile", DynamixelProfile(
        q0=s.q0, v_max=v_max, a_max=a_max, period_s=period, q_lower=Q_LOWER, q_upper=Q_UPPER))
    builder.Connect(profile.get_output_port(), plant.get_desired_state_input_port(arm))
    rest = builder.AddNamedSystem("module_rest", ConstantVectorSource(
        np.zeros(2 * len(MODULE_JOINTS))))
    builder.Connect(rest.get_output_port(), plant.get_desired_state_input_port(module))
    builder.ExportInput(profile.GetInputPort("position_command"), "arm_position_command")

    present = builder.AddNamedSystem("present_position", PresentPosition(
        n=len(JOINT_NAMES), period_s=period, ticks_per_turn=s.ticks_per_turn, q0=s.q0))
    builder.Connect(plant.get_state_output_port(arm), present.get_input_port())
    builder.ExportOutput(present.get_output_port(), "arm_position_measured")

    # The MARG at S on the pad body.
    pad = plant.GetBodyByName(PAD_BODY, module)
    # S and F are frames of bodies welded to the pad: their poses in the pad body's frame.
    default_context = plant.CreateDefaultContext()
    X_BS = plant.CalcRelativeTransform(default_context, pad.body_frame(),
                                       plant.GetFrameByName(SENSOR_FRAME, module))
    X_BF = plant.CalcRelativeTransform(default_context, pad.body_frame(),
                                       plant.GetFrameByName(FACE_FRAME, module))
    gravity = plant.gravity_field().gravity_vector()
    accel = builder.AddNamedSystem("accelerometer_true", Accelerometer(pad, X_BS, gravity))
    gyro = builder.AddNamedSystem("gyroscope_true", Gyroscope(pad, X_BS))
    for sensor in (accel, gyro):
        builder.Connect(plant.get_body_poses_output_port(), sensor.get_body_poses_input_port())
        builder.Connect(plant.get_body_spatial_velocities_output_port(),
                        sensor.get_body_velocities_input_port())
    builder.Connect(plant.get_body_spatial_accelerations_output_port(),
                    accel.get_body_accelerations_input_port())
    pose_S = builder.AddNamedSystem("X_WS", SensorPose(body_index=pad.index(), X_BS=X_BS))
    pose_F = builder.AddNamedSystem("X_WF", SensorPose(body_index=pad.index(), X_BS=X_BF))
    for p in (pose_S, pose_F):
        builder.Connect(plant.get_body_poses_output_port(), p.get_input_port())
    seed = scenario.seed
    mg = scenario.magnetometer
    marg = builder.AddNamedSystem("marg", Marg(
        accel=ThreeAxisModel.from_config(scenario.accelerometer, seed=seed, stream=STREAM_ACCEL),
        gyro=ThreeAxisModel.from_config(scenario.gyroscope, seed=seed, stream=STREAM_GYRO),
        mag=ThreeAxisModel(full_scale=mg.full_scale, lsb=mg.lsb, noise_density=mg.noise_density,
                           bias_std=0.0, rate_hz=mg.rate_hz, seed=seed, stream=STREAM_MAG,
                           offset=mg.hard_iron_uT),
        B_W=earth_field_W(mg.field_uT, mg.inclination_deg, mg.north_heading_deg)))
    builder.Connect(accel.get_measurement_output_port(), marg.GetInputPort("accel_truth"))
    builder.Connect(gyro.get_measurement_output_port(), marg.GetInputPort("gyro_truth"))
    builder.Connect(pose_S.get_output_port(), marg.GetInputPort("X_WS"))
    sensors = {name: marg.GetOutputPort(name) for name in IMU_PORTS}

    # The barometer, driven by the pad's compressive contact force.
    force = builder.AddNamedSystem("pad_force", PadForce(bodies=[pad.index()],
                                                         geometries=pad_geometries))
    builder.Connect(plant.get_contact_results_output_port(),
                    force.GetInputPort("contact_results"))
    builder.Connect(pose_S.get_output_port(), force.GetInputPort("X_WS"))
    baro = builder.AddNamedSystem("barometer", Barometer(
        BarometerModel.from_config(scenario.barometer, seed=seed)))
    builder.Connect(force.GetOutputPort("compression_N"), baro.get_input_port())
    sensors["pressure_kPa"] = baro.get_output_port()

    # Sim-only truth: which non-pad geometry touched what (names for the report).
    inspector = scene_graph.model_inspector()
    names = {gid.get_value(): inspector.GetName(gid)
             for gid in inspector.GetAllGeometryIds(Role.kProximity)}
    collisions = builder.AddNamedSystem("collision_log", CollisionLog(
        names, [g.get_value() for g in pad_geometries], period_s=scenario.plant.time_step))
    builder.Connect(plant.get_contact_results_output_port(), collisions.get_input_port())
    q_true = builder.AddNamedSystem("q_true", _Select(2 * len(JOINT_NAMES), 0, len(JOINT_NAMES)))
    builder.Connect(plant.get_state_output_port(arm), q_true.get_input_port())
    truth = {
        "sim_contact_results": plant.get_contact_results_output_port(),
        "sim_collisions": collisions.get_output_port(),
        "sim_X_WS_true": pose_S.get_output_port(),
        "sim_X_WF_true": pose_F.get_output_port(),
        "sim_pad_force_N": force.GetOutputPort("f_W"),
        "sim_pad_compression_N": force.GetOutputPort("compression_N"),
        "sim_contact_point_W": force.GetOutputPort("p_WC"),
        "sim_q_true": q_true.get_output_port(),
        "sim_arm_state": plant.get_state_output_port(arm),
        "sim_plant_state": plant.get_state_output_port(),
        "sim_q_desired": profile.get_output_port(),
        "sim_accel_true_S": accel.get_measurement_output_port(),
        "sim_gyro_true_S": gyro.get_measurement_output_port(),
        "sim_query_object": scene_graph.get_query_output_port(),
        "sim_body_poses": plant.get_body_poses_output_port(),
    }
    if sensor_stage is not None:
        # A stage between the raw sensor readings and the exported ports (e.g. a texture
        # excitation model): it gets every raw and truth port, returns replacements.
        replaced = sensor_stage(builder, {**sensors, **truth})
        unknown = set(replaced) - set(sensors)
        if unknown:
            raise ValueError(f"make_station: sensor_stage returned {sorted(unknown)}; it may "
                             f"only replace {sorted(sensors)}")
        sensors.update(replaced)
    for name, port in {**sensors, **truth}.items():
        builder.ExportOutput(port, name)

    if meshcat is not None:
        params = MeshcatVisualizerParams()
        params.publish_period = scenario.visualization.publish_period_s
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)
        if scenario.visualization.show_collision:
            cparams = MeshcatVisualizerParams()
            cparams.role = Role.kProximity
            cparams.prefix = "collision"
            cparams.default_color = Rgba(0.8, 0.3, 0.3, 0.3)
            cparams.publish_period = scenario.visualization.publish_period_s
            MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, cparams)

    diagram = builder.Build()
    diagram.set_name("station")
    check_station(diagram, allow_sim=True)
    return diagram


def frame_poses_from_states(station: Diagram, states: np.ndarray, frame_names,
                            ) -> dict[str, np.ndarray]:
    """Poses in W of the tactile module's frames ``frame_names`` (e.g. ``SENSOR_FRAME``,
    ``FACE_FRAME``) at each row of ``states`` (N, nq + nv), the station's ``sim_plant_state``
    samples; returns name -> (N, 12) rows [p_WX (3); R_WX row-major (9)].

    The same poses as the ``sim_X_WS_true`` / ``sim_X_WF_true`` ports (X_WB X_BS of the pad
    body) but computed once after a run instead of at every logged sample of it."""
    plant = station.GetSubsystemByName("plant")
    module = plant.GetModelInstanceByName(MODULE_MODEL_NAME)
    context = plant.CreateDefaultContext()
    world = plant.world_frame()
    frames = {name: plant.GetFrameByName(name, module) for name in frame_names}
    states = np.asarray(states, dtype=float).reshape(-1, plant.num_multibody_states())
    nq = plant.num_positions()
    out = {name: np.empty((len(states), 12)) for name in frames}
    for i, x in enumerate(states):
        plant.SetPositions(context, x[:nq])
        for name, frame in frames.items():
            m = plant.CalcRelativeTransform(context, world, frame).GetAsMatrix34()
            row = out[name][i]
            row[:3] = m[:, 3]
            row[3:] = m[:, :3].ravel()
    return out


def station_surface(scenario: Scenario):
    """The truth Surface the simulated station of ``scenario`` is built around (for metrics)."""
    return surface_from_config(scenario.surface, scenario.survey.region)


__all__ = ["frame_poses_from_states", "make_station",
           "mesh_resolution", "obj_text", "station_surface", "surface_from_config"]

