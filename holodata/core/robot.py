"""The Unitree G1 29-DoF description: the one source of truth for robot constants.

Joint order is the order of the hinge joints in the MJCF (checked against `G1_JOINT_NAMES`); body order is
the MJCF body order without `world` (30 bodies, pelvis first). Gains follow the training peers (HoloMotion,
mjlab): kp = armature·ω², kd = 2·ζ·armature·ω with ω = 2π·10 Hz, ζ = 2, and action scale 0.25·effort/kp.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from holodata.core.errors import HoloError

ROBOT_XML_ENV = "HOLO_ROBOT_XML"
# What a user without internet (or without the package's download) can do instead.
ROBOT_WAYS_OUT = (f"set MENAGERIE_ROOT to a local mujoco-menagerie copy, set {ROBOT_XML_ENV} to a G1 29-DoF MJCF, "
                  "or pass --robot-xml")

G1_JOINT_NAMES: tuple[str, ...] = tuple(
    f"{n}_joint"
    for n in (
        "left_hip_pitch", "left_hip_roll", "left_hip_yaw", "left_knee", "left_ankle_pitch", "left_ankle_roll",
        "right_hip_pitch", "right_hip_roll", "right_hip_yaw", "right_knee", "right_ankle_pitch",
        "right_ankle_roll",
        "waist_yaw", "waist_roll", "waist_pitch",
        "left_shoulder_pitch", "left_shoulder_roll", "left_shoulder_yaw", "left_elbow", "left_wrist_roll",
        "left_wrist_pitch", "left_wrist_yaw",
        "right_shoulder_pitch", "right_shoulder_roll", "right_shoulder_yaw", "right_elbow", "right_wrist_roll",
        "right_wrist_pitch", "right_wrist_yaw",
    )
)


@dataclass(frozen=True)
class Motor:
    """A G1 actuator type: reflected rotor inertia (kg·m²) and effort limit (N·m)."""

    name: str
    armature: float
    effort_limit: float


# Rotor inertias as the peers use them; they reproduce the peers' rounded kp/kd table (HoloMotion, mjlab) exactly.
MOTORS = {
    "7520-14": Motor("7520-14", 0.010177520, 88.0),
    "7520-22": Motor("7520-22", 0.025101925, 139.0),
    "2x5020": Motor("2x5020", 2 * 0.003609725, 50.0),
    "5020": Motor("5020", 0.003609725, 25.0),
    "4010": Motor("4010", 0.00425, 5.0),
}

_MOTOR_OF = {
    "hip_pitch": "7520-14", "hip_yaw": "7520-14", "waist_yaw": "7520-14",
    "hip_roll": "7520-22", "knee": "7520-22",
    "ankle_pitch": "2x5020", "ankle_roll": "2x5020", "waist_roll": "2x5020", "waist_pitch": "2x5020",
    "shoulder_pitch": "5020", "shoulder_roll": "5020", "shoulder_yaw": "5020", "elbow": "5020",
    "wrist_roll": "5020",
    "wrist_pitch": "4010", "wrist_yaw": "4010",
}

NATURAL_FREQ_HZ = 10.0
DAMPING_RATIO = 2.0
ACTION_SCALE_FACTOR = 0.25

# HoloMotion's nominal pose (mjlab uses waist pitch 0; we follow HoloMotion, the report's code).
_DEFAULT_POSE = {
    "hip_pitch": -0.312, "knee": 0.669, "ankle_pitch": -0.363, "elbow": 0.6, "shoulder_pitch": 0.2,
    "left_shoulder_roll": 0.2, "right_shoulder_roll": -0.2, "waist_pitch": 0.1,
}

PELVIS = "pelvis"
TORSO = "torso_link"
FOOT_BODIES = ("left_ankle_roll_link", "right_ankle_roll_link")
WRIST_BODIES = ("left_wrist_yaw_link", "right_wrist_yaw_link")
# Key bodies for root-relative tracking rewards and auxiliary heads (HoloMotion's set for the G1).
KEY_BODIES = (
    "pelvis",
    "left_hip_roll_link", "left_knee_link", "left_ankle_roll_link",
    "right_hip_roll_link", "right_knee_link", "right_ankle_roll_link",
    "torso_link",
    "left_shoulder_roll_link", "left_elbow_link", "left_wrist_yaw_link",
    "right_shoulder_roll_link", "right_elbow_link", "right_wrist_yaw_link",
)
# The report's local five-point set B5 and termination set Bz.
FIVE_POINT_BODIES = (TORSO, *WRIST_BODIES, *FOOT_BODIES)
TERMINATION_BODIES = (PELVIS, *FOOT_BODIES, *WRIST_BODIES)
# Bodies allowed to touch the ground without an "undesired contact" penalty.
CONTACT_ALLOWED_BODIES = FOOT_BODIES


def _joint_key(joint_name: str) -> str:
    base = joint_name.removesuffix("_joint")
    return base.removeprefix("left_").removeprefix("right_")


@dataclass(frozen=True)
class RobotSpec:
    """Everything the pipeline needs to know about the robot. Arrays are (29,) in joint order.

    Angles in rad, torques in N·m, gains in N·m/rad and N·m·s/rad, lengths in m.
    """

    xml_path: Path
    joint_names: tuple[str, ...]
    body_names: tuple[str, ...]
    dof_lower: np.ndarray
    dof_upper: np.ndarray
    default_dof_pos: np.ndarray
    default_root_height: float
    motor: tuple[str, ...]
    armature: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    effort_limit: np.ndarray
    action_scale: np.ndarray
    key_bodies: tuple[str, ...] = KEY_BODIES
    foot_bodies: tuple[str, ...] = FOOT_BODIES
    foot_geoms: tuple[int, ...] = field(default=())

    @property
    def num_dofs(self) -> int:
        return len(self.joint_names)

    @property
    def num_bodies(self) -> int:
        return len(self.body_names)

    def body_index(self, name: str) -> int:
        try:
            return self.body_names.index(name)
        except ValueError:
            raise HoloError(self.xml_path, f"the robot has no body named {name!r}") from None

    def body_indices(self, names) -> np.ndarray:
        return np.array([self.body_index(n) for n in names], dtype=np.int64)


def resolve_robot_xml(robot_xml: str | os.PathLike | None = None) -> Path:
    """The G1 MJCF: an explicit path, else `$HOLO_ROBOT_XML`, else mujoco-menagerie's `unitree_g1`.

    mujoco-menagerie honours `$MENAGERIE_ROOT` (a local copy) and otherwise downloads the model once.
    """
    if robot_xml is None:
        robot_xml = os.environ.get(ROBOT_XML_ENV) or None
    if robot_xml is not None:
        path = Path(robot_xml)
        if not path.is_file():
            raise HoloError(path, "robot MJCF not found")
        return path.resolve()
    import mujoco_menagerie

    try:
        return (Path(mujoco_menagerie.get("unitree_g1").path()) / "g1.xml").resolve()
    except (mujoco_menagerie.MenagerieError, OSError) as e:
        raise HoloError(None, f"cannot get the G1 model from mujoco-menagerie ({' '.join(str(e).split())}); "
                              f"{ROBOT_WAYS_OUT}") from None


def _load_model(xml_path: Path) -> mujoco.MjModel:
    try:
        return mujoco.MjModel.from_xml_path(str(xml_path))
    except Exception as e:  # mujoco raises ValueError with a multi-line message
        raise HoloError(xml_path, f"cannot load MJCF: {str(e).splitlines()[0]}") from None


def g1(robot_xml: str | None = None) -> RobotSpec:
    """The G1 29-DoF spec, read from the MJCF and checked against the expected joint order; built once per process
    and MJCF, however it is asked for (`g1()` and `g1(None)` are one spec, not two loads of the model)."""
    return _g1(robot_xml)


@functools.lru_cache(maxsize=4)
def _g1(robot_xml: str | None) -> RobotSpec:
    xml_path = resolve_robot_xml(robot_xml)
    model = _load_model(xml_path)
    hinge = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    names = tuple(model.joint(j).name for j in hinge)
    if names != G1_JOINT_NAMES:
        raise HoloError(xml_path, f"expected the G1's 29 hinge joints in order, found {len(names)}: "
                        f"{', '.join(names[:4])}...")
    if model.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE:
        raise HoloError(xml_path, "the first joint must be the floating base (free joint)")
    body_names = tuple(model.body(b).name for b in range(1, model.nbody))
    motor = tuple(_MOTOR_OF[_joint_key(n)] for n in names)
    armature = np.array([MOTORS[m].armature for m in motor])
    effort = np.array([MOTORS[m].effort_limit for m in motor])
    omega = 2.0 * np.pi * NATURAL_FREQ_HZ
    kp = armature * omega**2
    kd = 2.0 * DAMPING_RATIO * armature * omega
    default = np.array([_DEFAULT_POSE.get(n.removesuffix("_joint"), _DEFAULT_POSE.get(_joint_key(n), 0.0))
                        for n in names])
    foot_body_ids = {model.body(b).id for b in FOOT_BODIES}
    foot_geoms = tuple(int(g) for g in range(model.ngeom)
                       if model.geom_bodyid[g] in foot_body_ids and _is_collision_geom(model, g))
    spec = RobotSpec(
        xml_path=xml_path,
        joint_names=names,
        body_names=body_names,
        dof_lower=model.jnt_range[hinge, 0].copy(),
        dof_upper=model.jnt_range[hinge, 1].copy(),
        default_dof_pos=default,
        default_root_height=0.0,
        motor=motor,
        armature=armature,
        kp=kp,
        kd=kd,
        effort_limit=effort,
        action_scale=ACTION_SCALE_FACTOR * effort / kp,
        foot_geoms=foot_geoms,
    )
    height = _standing_root_height(model, spec)
    return RobotSpec(**{**spec.__dict__, "default_root_height": height})


def _is_collision_geom(model: mujoco.MjModel, g: int) -> bool:
    return bool(model.geom_contype[g] or model.geom_conaffinity[g])


def _standing_root_height(model: mujoco.MjModel, spec: RobotSpec) -> float:
    """Pelvis height (m) at which the default pose's lowest foot geom just touches z = 0."""
    data = mujoco.MjData(model)
    data.qpos[:] = 0.0
    data.qpos[3] = 1.0
    data.qpos[7:] = spec.default_dof_pos
    mujoco.mj_kinematics(model, data)
    lowest = min(data.geom_xpos[g, 2] - model.geom_size[g, 0] for g in spec.foot_geoms)
    return float(-lowest)


def build_kinematic_model(spec: RobotSpec | None = None, floor: bool = True) -> mujoco.MjModel:
    """The robot as in its MJCF (plus a floor plane for contact queries), for FK, IK and checks.

    Actuators, if the MJCF has any, are irrelevant here and left as they are.
    """
    spec = spec or g1()
    mj = mujoco.MjSpec.from_file(str(spec.xml_path))
    if floor:
        _add_floor(mj)
    return mj.compile()


def build_sim_model(spec: RobotSpec | None = None, timestep: float = 0.005, floor: bool = True,
                    collision: str = "full") -> mujoco.MjModel:
    """The simulation model: floor, 200 Hz physics, armature set, and one position actuator per joint
    with the table's PD gains (force = kp·(ctrl − q) − kd·q̇, clamped to the effort limit).

    Whatever actuators the MJCF brings (menagerie's kp-500 ones) are removed first. Collision geometry only
    (see `sim_spec`): render with `build_kinematic_model`. `collision`: one of `COLLISION_MODELS`.
    """
    return sim_spec(spec, timestep, floor, collision).compile()


# What collides in the simulation model. "full": every collision geom of the MJCF with the ground and with
# each other (MuJoCo skips parent–child pairs), the robot as built, for evaluation. "minimal", for training:
# every collision geom with the ground, no robot–robot contact. Ground contact stays whole because clips
# that kneel, sit or fall need it (pd-replay of the fall-and-get-up clip lost a third of its tracked frames
# with only the soles colliding); self-contact is dropped because it is what costs (a third of a physics
# step on the walking clip) and does not move the tracking metrics (pd-replay on 2 s windows of the real
# clips, in `tests/test_collision.py` and the README).
COLLISION_MODELS = ("full", "minimal")
# Contact bit of the ground (floor, terrain): geoms collide when one's contype shares a bit with the other's
# conaffinity. The ground has it in both; robot geoms in the minimal model only as conaffinity, so two robot
# geoms never meet.
GROUND_BIT = 1


def sim_spec(spec: RobotSpec | None = None, timestep: float = 0.005, floor: bool = True,
             collision: str = "full") -> mujoco.MjSpec:
    """The MjSpec `build_sim_model` compiles, for variants that add to the world (terrain, whose ground
    geoms must have contype and conaffinity 1).

    Visual-only geoms are dropped and every collision mesh is replaced by its convex hull's vertices: MuJoCo
    collides meshes by their hulls anyway, and the full meshes (190k vertices, a face BVH) made each G1 copy
    75 MB, which the training environments hold one of per environment; this one is 14 MB. Masses and
    inertias come from the MJCF's inertial elements, so the dynamics are unchanged. `collision` (one of
    `COLLISION_MODELS`) only sets contype/conaffinity, so both models have the same geoms in the same order.
    """
    if collision not in COLLISION_MODELS:
        raise HoloError(None, f"unknown collision model {collision!r} (one of {', '.join(COLLISION_MODELS)})")
    spec = spec or g1()
    mj = mujoco.MjSpec.from_file(str(spec.xml_path))
    _collision_hulls_only(mj)
    if collision == "minimal":
        for g in mj.geoms:
            if g.parent.name != mj.worldbody.name:  # geoms of the world (an MJCF's own floor) are ground
                g.contype, g.conaffinity = 0, GROUND_BIT
    mj.option.timestep = timestep
    mj.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    for act in list(mj.actuators):
        mj.delete(act)
    for key in list(mj.keys):
        mj.delete(key)  # keyframes sized for the old actuators would no longer compile
    if floor:
        _add_floor(mj)
    for j, name in enumerate(spec.joint_names):
        mj.joint(name).armature = float(spec.armature[j])
        act = mj.add_actuator()
        act.name = name.removesuffix("_joint")
        act.target = name
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.set_to_position(kp=float(spec.kp[j]), kv=float(spec.kd[j]))
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = np.array([-spec.effort_limit[j], spec.effort_limit[j]])
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
    return mj


def _collision_hulls_only(mj: mujoco.MjSpec) -> None:
    """Delete geoms that collide with nothing and unused meshes; reduce the rest to their hull vertices."""
    for g in [g for g in mj.geoms if g.contype == 0 and g.conaffinity == 0]:
        mj.delete(g)
    used = {g.meshname for g in mj.geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH}
    for mesh in [m for m in mj.meshes if m.name not in used]:
        mj.delete(mesh)
    if not used:
        return
    model = mj.compile()
    for mesh in list(mj.meshes):
        i = model.mesh(mesh.name).id
        # mesh_graph: numvert, numface, vert_edgeadr[numvert], vert_globalid[numvert], ...
        graph = model.mesh_graph[model.mesh_graphadr[i]:]
        hull = graph[2 + graph[0]: 2 + 2 * graph[0]]
        vert = model.mesh_vert[model.mesh_vertadr[i] + hull]
        # Compiled vertices sit in the mesh's inertial frame; give the hull back in asset coordinates (scale
        # applied) so that the geoms keep their placement.
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, model.mesh_quat[i])
        name = mesh.name
        mj.delete(mesh)
        hull_mesh = mj.add_mesh()
        hull_mesh.name = name
        hull_mesh.uservert = (vert @ rot.reshape(3, 3).T + model.mesh_pos[i]).ravel().tolist()


def _add_floor(mj: mujoco.MjSpec) -> None:
    if any(g.type == mujoco.mjtGeom.mjGEOM_PLANE for g in mj.worldbody.geoms):
        return
    floor = mj.worldbody.add_geom()
    floor.name = "floor"
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = np.array([0.0, 0.0, 0.05])
    floor.contype = GROUND_BIT
    floor.conaffinity = GROUND_BIT
