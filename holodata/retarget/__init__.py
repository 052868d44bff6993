"""Human → G1 retargeting: scaled targets from a `HumanMotion`, contact-aware feet, and differential IK in mink.

Pipeline of one clip (every frame 50 fps, world frame Z-up, m, rad, quaternions w x y z):

1. `build_targets`: per robot body a target position and orientation. The trunk (hips, torso, shoulders) is
   the robot's own rest geometry turned by the human's rotations; limbs follow the human's bones, each scaled
   to the robot's segment length; the root trajectory gets the scale that puts the scaled ankles at the
   robot's foot height wherever `detect_contacts` finds a human foot planted (low and slow).
2. `plant_feet`: while planted, the robot foot target lies on the floor (sole at z = 0), turns about the heel
   or ball the human turns about, and moves only once the human's foot has moved `slide_tol_m`; it eases in
   and out of contact.
3. `Retargeter.solve`: per frame, mink `FrameTask`s + a `PostureTask` towards the default pose, under mink's
   `ConfigurationLimit` and a joint `VelocityLimit`, a `FloorLimit` and a `SelfCollisionLimit` (mink limits
   defined here), all passed to `mink.solve_ik` by keyword. Each frame is warm-started from the previous one
   and solved at most `max_iters` times, stopping early by a rule on the weighted task error.
4. `retarget_report`: key-body error against the scaled human targets, foot-contact error, joint-limit
   violations, floor penetration, self-collision, jerk.

Mapping configurations are data (`holodata/retarget/configs/retarget_<skeleton>.toml`), loaded by `load_config`.
"""

from __future__ import annotations

import functools
import hashlib
import json
import time
import zipfile
from dataclasses import dataclass, field, replace
from pathlib import Path

import mink
import mujoco
import numpy as np

from holodata.core import rotations as rot
from holodata.core import stamps
from holodata.core.config import read_toml
from holodata.core.contacts import ContactChecker
from holodata.core.errors import HoloError
from holodata.core.files import sha256_file
from holodata.core.robot import RobotSpec, build_kinematic_model, g1
from holodata.formats.human import HumanMotion, resample
from holodata.formats.motion import DEFAULT_FPS, RobotMotion

CONFIG_DIR = Path(__file__).parent / "configs"
ANCHORS = ("root", "rigid", "bone")
SOLVER = "daqp"
# The first frame is solved until a solve removes less than this share of the remaining error.
SETTLE_TOL = 0.01
# No human joint moves faster than this (sprinting feet peak near 10 m/s; ProtoMotions' body-speed filter is 15).
MAX_HUMAN_SPEED_MPS = 15.0
# Joint-limit excess below this is float noise at the bound (the validator's tolerance).
LIMIT_TOL_RAD = 1e-3
# Geoms whose bounding box comes closer to the floor than this enter the floor limit (one QP row each). A fast
# foot can still cross the floor within one solve from further away, or through the limit's linearisation;
# `Retargeter._lift_above_floor` catches both after the frame, so the horizon only trades rows for lifts.
FLOOR_DETECTION_M = 0.05
# Self-collision pairs closer than the margin plus this enter the collision limit.
SELF_DETECTION_M = 0.01


# --- configuration ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BodyMap:
    """One robot body driven by one human joint (see the config files for the meaning of `anchor`)."""

    robot: str
    human: str
    anchor: str
    parent: str | None = None
    frame: str = "parent"
    position_weight: float = 1.0
    orientation_weight: float = 0.0
    scale: float = 1.0


@dataclass(frozen=True)
class IKSettings:
    """Solver settings (the packaged configs' values as defaults; see them for the reasons).

    damping: QP Levenberg-Marquardt damping · posture_weight / arm_posture_weight: PostureTask costs per rad ·
    max_iters: solves per frame · stop_tol, stop_abs: stopping rule (`Retargeter._iterate`) ·
    max_joint_speed: rad/s per solve · floor_margin_m, self_margin_m: clearances, m.
    """

    damping: float = 1.0
    posture_weight: float = 0.02
    arm_posture_weight: float = 1.5
    max_iters: int = 2
    stop_tol: float = 0.2
    stop_abs: float = 1e-4
    max_joint_speed: float = 20.0
    floor_margin_m: float = 0.0
    self_collision: bool = True
    self_margin_m: float = 0.012


@dataclass(frozen=True)
class ContactSettings:
    """Foot-contact detection on the human and the planted robot foot.

    joints: per side the human contact joints, ankle first · robot: per side the robot foot body ·
    height_m / speed_mps / min_frames: detection thresholds · blend_frames: ease in and out ·
    slide_tol_m: dead band of the planted pivot · pivot_forward_m: per contact joint, its robot counterpart's
    offset ahead of the foot body origin, m · position_weight / orientation_weight: planted foot task costs.
    """

    joints: tuple[tuple[str, ...], tuple[str, ...]]
    robot: tuple[str, str]
    height_m: float = 0.10
    speed_mps: float = 0.2
    min_frames: int = 4
    blend_frames: int = 4
    slide_tol_m: float = 0.02
    pivot_forward_m: tuple[float, ...] = (0.0, 0.12)
    position_weight: float = 50.0
    orientation_weight: float = 10.0


@dataclass(frozen=True)
class RetargetConfig:
    """A mapping from one source skeleton to the robot. `sha256` is the hash of the file it came from."""

    skeleton: str
    bodies: tuple[BodyMap, ...]
    ik: IKSettings
    contact: ContactSettings
    collision_groups: dict[str, tuple[str, ...]] = field(default_factory=dict)
    collision_pairs: tuple[tuple[str, str], ...] = ()
    path: str = ""
    sha256: str = ""

    def body_names(self) -> tuple[str, ...]:
        return tuple(b.robot for b in self.bodies)


def config_path_for(skeleton: str) -> Path:
    """The packaged configuration for a skeleton name ('smpl', 'lafan1', 'cmu')."""
    path = CONFIG_DIR / f"retarget_{skeleton}.toml"
    if not path.is_file():
        known = sorted(p.stem.removeprefix("retarget_") for p in CONFIG_DIR.glob("retarget_*.toml"))
        raise HoloError(None, f"no retarget config for skeleton {skeleton!r} (packaged: {', '.join(known)}); "
                              "pass one with --config")
    return path


def _fields(cls, table: dict, path, where: str) -> dict:
    names = set(cls.__dataclass_fields__)
    unknown = sorted(set(table) - names)
    if unknown:
        raise HoloError(path, f"unknown key {unknown[0]!r} in {where}")
    return table


def load_config(path: str | Path) -> RetargetConfig:
    """Read and check a TOML mapping configuration (structure only; `check_config` checks names)."""
    path = Path(path)
    raw = read_toml(path)
    raw_bytes = path.read_bytes()
    try:
        bodies = []
        for i, b in enumerate(raw.get("body", [])):
            b = dict(_fields(BodyMap, b, path, f"[[body]] #{i + 1}"))
            bodies.append(BodyMap(**b))
        ik = IKSettings(**_fields(IKSettings, raw.get("ik", {}), path, "[ik]"))
        c = dict(raw["contact"])
        if "pivot_forward_m" in c:
            c["pivot_forward_m"] = tuple(float(x) for x in c["pivot_forward_m"])
        contact = ContactSettings(
            joints=(tuple(c.pop("joints_left")), tuple(c.pop("joints_right"))),
            robot=(c.pop("robot_left"), c.pop("robot_right")),
            **_fields(ContactSettings, c, path, "[contact]"))
        col = dict(raw.get("collision", {}))
        pairs = tuple(tuple(p) for p in col.pop("pairs", ()))
        groups = {k: tuple(v) for k, v in col.items()}
        skeleton = str(raw["skeleton"])
    except KeyError as e:
        raise HoloError(path, f"missing key {e.args[0]!r}") from None
    except TypeError as e:
        raise HoloError(path, f"malformed config ({e})") from None
    if not bodies:
        raise HoloError(path, "no [[body]] entries")
    seen: set[str] = set()
    for b in bodies:
        if b.anchor not in ANCHORS:
            raise HoloError(path, f"body {b.robot!r}: anchor must be one of {', '.join(ANCHORS)}, got {b.anchor!r}")
        if (b.anchor == "root") != (b.parent is None):
            raise HoloError(path, f"body {b.robot!r}: exactly the root body has no parent")
        if b.parent is not None and b.parent not in seen:
            raise HoloError(path, f"body {b.robot!r}: parent {b.parent!r} must be listed before it")
        if b.frame not in ("parent", "self"):
            raise HoloError(path, f"body {b.robot!r}: frame must be 'parent' or 'self'")
        if min(b.position_weight, b.orientation_weight) < 0 or b.scale <= 0:
            raise HoloError(path, f"body {b.robot!r}: weights must be ≥ 0 and scale > 0")
        seen.add(b.robot)
    if sum(b.anchor == "root" for b in bodies) != 1:
        raise HoloError(path, "exactly one body must have anchor = 'root'")
    for a, b in pairs:
        for g in (a, b):
            if g not in groups:
                raise HoloError(path, f"collision pair names unknown group {g!r}")
    for joints in contact.joints:
        if len(joints) != len(contact.pivot_forward_m):
            raise HoloError(path, "contact.pivot_forward_m needs one offset per contact joint")
    if ik.max_iters < 1:
        raise HoloError(path, "ik.max_iters must be ≥ 1")
    return RetargetConfig(skeleton, tuple(bodies), ik, contact, groups, pairs, str(path),
                          hashlib.sha256(raw_bytes).hexdigest())


def check_config(config: RetargetConfig, spec: RobotSpec, human: HumanMotion | None = None) -> None:
    """Every robot body the config names exists on the robot; every human joint in the motion."""
    robot_names = set(spec.body_names)
    named = [b.robot for b in config.bodies] + [b.parent for b in config.bodies if b.parent]
    named += list(config.contact.robot) + [n for g in config.collision_groups.values() for n in g]
    for n in named:
        if n not in robot_names:
            raise HoloError(config.path, f"names body {n!r}, which the robot ({spec.xml_path.name}) lacks")
    for foot in config.contact.robot:
        if foot not in config.body_names():
            raise HoloError(config.path, f"contact foot {foot!r} has no [[body]] entry")
    if human is None:
        return
    joints = set(human.joint_names)
    for n in [b.human for b in config.bodies] + [j for js in config.contact.joints for j in js]:
        if n not in joints:
            raise HoloError(human.metadata.get("source_file"),
                            f"has no joint {n!r} that config {Path(config.path).name} maps "
                            f"(skeleton {human.skeleton!r}); pass a matching --config")


# --- rest geometry ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RobotRest:
    """The robot at q = 0 (upright, facing +X, pelvis origin at the world origin).

    pos / quat: body name → (3,) m, (4,) wxyz · pelvis_height_m: pelvis height with the feet flat on z = 0 ·
    foot_height_m: height of a foot body origin above the floor when that foot is flat on it.
    """

    pos: dict[str, np.ndarray]
    quat: dict[str, np.ndarray]
    pelvis_height_m: float
    foot_height_m: float
    sole: np.ndarray  # (S, 3) lowest points of the foot's collision geoms, foot body frame, m


def robot_rest(model: mujoco.MjModel, spec: RobotSpec) -> RobotRest:
    """The robot's rest geometry from forward kinematics at q = 0."""
    data = mujoco.MjData(model)
    data.qpos[:] = 0.0
    data.qpos[3] = 1.0
    mujoco.mj_kinematics(model, data)
    names = spec.body_names
    pos = {n: data.xpos[model.body(n).id].copy() for n in names}
    quat = {n: data.xquat[model.body(n).id].copy() for n in names}
    foot = model.body(spec.foot_bodies[0]).id
    geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == foot and model.geom_contype[g]]
    sole = min(data.geom_xpos[g, 2] - model.geom_rbound[g] for g in geoms)
    # Foot body frame = world at q = 0 up to the origin; sphere bottoms are exact, other geoms' centres rough.
    points = np.array([data.geom_xpos[g] - data.xpos[foot] - [0.0, 0.0, model.geom_rbound[g]] for g in geoms])
    return RobotRest(pos, quat, float(-sole), float(data.xpos[foot, 2] - sole), points)


def human_rest_positions(human: HumanMotion) -> np.ndarray:
    """(J, 3) joint positions of the human's rest pose (world axes, root at the origin), m.

    With rest-relative joint rotations, p_child − p_parent = R_parent · (rest bone), so each rest bone is
    R_parentᵀ (p_child − p_parent); averaging over frames absorbs float noise of the importer.
    """
    par = human.parents
    k = np.arange(1, len(par))
    bones = rot.quat_apply(rot.quat_conj(human.joint_quat_w[:, par[k]]),
                           human.joint_pos_w[:, k] - human.joint_pos_w[:, par[k]]).mean(axis=0)
    rest = np.zeros((len(par), 3))
    for j in k:
        rest[j] = rest[par[j]] + bones[j - 1]
    return rest


def _align_quat(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The shortest rotation (4,) taking direction a onto direction b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-9:
        if c > 0:
            return np.array([1.0, 0.0, 0.0, 0.0])
        # Opposite directions: any perpendicular axis does.
        perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return np.concatenate([[0.0], perp / np.linalg.norm(perp)])
    return rot.quat_from_rotvec(axis / s * np.arctan2(s, c))


# --- targets ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Targets:
    """Per-frame IK targets of K robot bodies (config order).

    pos: (T, K, 3) world m · quat: (T, K, 4) wxyz · position_weight / orientation_weight: (T, K) task costs ·
    contact: (T, 2) planted flags of the left and right foot · pivot_m: (T, 2) forward offset (m, foot frame)
    of the point each planted foot turns about · scale: the scales used (for the report).
    """

    bodies: tuple[str, ...]
    pos: np.ndarray
    quat: np.ndarray
    position_weight: np.ndarray
    orientation_weight: np.ndarray
    contact: np.ndarray
    pivot_m: np.ndarray
    scale: dict = field(default_factory=dict)

    def replace(self, **changes) -> Targets:
        return replace(self, **changes)


def rest_alignment(config: RetargetConfig, rest: RobotRest, hrest: np.ndarray, idx: dict[str, int]
                   ) -> dict[str, np.ndarray]:
    """Per robot body the rotation (4,) that turns the robot's rest pose into the human's, segment by segment.

    A body owning a limb segment (its first "bone" child) gets the shortest rotation taking that segment's
    robot rest direction, already turned by the parent's alignment, onto the human's rest direction, composed
    with the parent's alignment; other bodies inherit their parent's. Composing along the chain keeps the twist
    consistent: the G1's forearm points forward at q = 0 and its upper arm down, SMPL's are both sideways, and
    the forearm's alignment is the upper arm's roll followed by straightening the elbow.
    """
    child = {}
    for b in config.bodies:
        if b.anchor == "bone" and b.parent not in child:
            child[b.parent] = b.robot
    align: dict[str, np.ndarray] = {}
    for b in config.bodies:
        a = align[b.parent] if b.parent else np.array([1.0, 0.0, 0.0, 0.0])
        c = child.get(b.robot)
        if c is not None:
            d_robot = rot.quat_apply(a, rest.pos[c] - rest.pos[b.robot])
            a = rot.quat_mul(_align_quat(d_robot, hrest[idx[c]] - hrest[idx[b.robot]]), a)
        align[b.robot] = a
    return align


def build_targets(human: HumanMotion, config: RetargetConfig, rest: RobotRest) -> Targets:
    """Scaled targets of every mapped body at every frame of `human`, with its foot contacts detected (the
    feet are not planted yet: see `plant_feet`).

    Limb bones are scaled to the robot's segment lengths, so only the root trajectory needs a scale of its
    own: the one that puts the scaled ankles at the robot's flat-foot height wherever the human's feet are
    planted (least squares over those frames); a clip without contacts falls back to the ratio of standing
    pelvis heights on the rest skeletons.
    """
    T = human.num_frames
    hrest = human_rest_positions(human)
    idx = {b.robot: human.index(b.human) for b in config.bodies}
    P, Q = human.joint_pos_w, human.joint_quat_w
    K = len(config.bodies)
    pos = np.empty((T, K, 3))
    quat = np.empty((T, K, 4))
    order = {b.robot: k for k, b in enumerate(config.bodies)}
    align = rest_alignment(config, rest, hrest, idx)
    scales = {}
    # Everything relative to the root first: the root's own scale comes last.
    for k, b in enumerate(config.bodies):
        j = idx[b.robot]
        offset = rot.quat_mul(align[b.robot], rest.quat[b.robot])
        quat[:, k] = rot.quat_mul(Q[:, j], np.broadcast_to(offset, (T, 4)))
        if b.anchor == "root":
            pos[:, k] = 0.0
            continue
        p = order[b.parent]
        if b.anchor == "rigid":
            fb = b.parent if b.frame == "parent" else b.robot
            v0 = rot.quat_apply(align[fb], rest.pos[b.robot] - rest.pos[b.parent])
            pos[:, k] = pos[:, p] + rot.quat_apply(Q[:, idx[fb]], np.broadcast_to(v0, (T, 3)))
        else:
            jp = idx[b.parent]
            s = b.scale * np.linalg.norm(rest.pos[b.robot] - rest.pos[b.parent]) / np.linalg.norm(hrest[j] - hrest[jp])
            scales[b.robot] = float(s)
            pos[:, k] = pos[:, p] + s * (P[:, j] - P[:, jp])
    contacts = detect_contacts(human, config.contact)
    root = next(b for b in config.bodies if b.anchor == "root")
    root_pos = P[:, idx[root.robot]]
    feet = [order[f] for f in config.contact.robot]
    # Scaled ankle height = s · z_root + (root-relative ankle height): solve for s over planted frames.
    z_root = np.concatenate([root_pos[contacts[:, i], 2] for i in range(2)])
    z_rel = np.concatenate([pos[contacts[:, i], feet[i], 2] for i in range(2)])
    if z_root.size:
        root_scale = float(np.dot(z_root, rest.foot_height_m - z_rel) / np.dot(z_root, z_root))
        scales["root_from"] = "contacts"
    else:
        foot_joints = [human.index(j) for js in config.contact.joints for j in js]
        root_scale = rest.pelvis_height_m / float(hrest[idx[root.robot], 2] - hrest[foot_joints, 2].min())
        scales["root_from"] = "rest pelvis height"
    root_scale *= root.scale
    scales["root"] = root_scale
    pos += root_scale * root_pos[:, None, :]
    pw = np.broadcast_to([b.position_weight for b in config.bodies], (T, K)).copy()
    ow = np.broadcast_to([b.orientation_weight for b in config.bodies], (T, K)).copy()
    return Targets(config.body_names(), pos, quat, pw, ow, contacts, np.zeros((T, 2)), scales)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of each run of True in a 1-D bool array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def detect_contacts(human: HumanMotion, contact: ContactSettings) -> np.ndarray:
    """(T, 2) bool: left / right human foot planted (lowest foot joint low and slow).

    Heights are over z = 0 (the importer aligns the ground); speed is the horizontal speed of the slowest of
    the foot's joints (a heel or ball that stays put while the other end of the foot moves).
    Runs shorter than `min_frames` are dropped and gaps shorter than it are closed: both are noise.
    """
    out = np.zeros((human.num_frames, 2), dtype=bool)
    dt = 1.0 / human.fps
    for side, joints in enumerate(contact.joints):
        p = human.joint_pos_w[:, [human.index(j) for j in joints]]
        low = p[..., 2].min(axis=1)
        vel = np.gradient(p[..., :2], dt, axis=0) if len(p) > 1 else np.zeros_like(p[..., :2])
        speed = np.linalg.norm(vel, axis=-1).min(axis=1)
        mask = (low < contact.height_m) & (speed < contact.speed_mps)
        for a, b in _runs(~mask):
            if 0 < a and b < len(mask) and b - a < contact.min_frames:
                mask[a:b] = True
        for a, b in _runs(mask):
            if b - a < contact.min_frames:
                mask[a:b] = False
        out[:, side] = mask
    return out


def _flat(q: np.ndarray) -> np.ndarray:
    """Only the heading (yaw about +Z) of orientations (..., 4)."""
    return rot.quat_from_axis("z", rot.quat_yaw(q))


def _dead_band(xy: np.ndarray, tol: float) -> np.ndarray:
    """A point (T, 2) that stays put while `xy` wanders less than `tol` from it and is dragged along, `tol`
    behind, when it wanders further: a planted foot rolls and pivots without sliding, yet never strays more
    than `tol` from the human's foot."""
    out = np.empty_like(xy)
    cur = xy[0].copy()
    for t in range(len(xy)):
        d = xy[t] - cur
        n = float(np.hypot(d[0], d[1]))
        if n > tol:
            cur = cur + d * (1.0 - tol / n)
        out[t] = cur
    return out


def _yaw_pitch(q: np.ndarray) -> np.ndarray:
    """Orientations (..., 4) with their roll about the forward axis removed (heading and pitch kept)."""
    x = rot.quat_apply(q, np.broadcast_to([1.0, 0.0, 0.0], q.shape[:-1] + (3,)))
    yaw = np.arctan2(x[..., 1], x[..., 0])
    pitch = np.arctan2(-x[..., 2], np.hypot(x[..., 0], x[..., 1]))
    return rot.quat_mul(rot.quat_from_axis("z", yaw), rot.quat_from_axis("y", pitch))


def plant_feet(targets: Targets, human: HumanMotion, config: RetargetConfig, rest: RobotRest) -> Targets:
    """Targets with every planted foot flat on the floor, easing in and out of contact.

    While planted, the sole's lowest point sits exactly on z = 0 and the foot keeps its heading. Each contact
    pins one pivot: of the human's contact joints (heel/ankle, toe) the one that travels least over it, at its
    robot counterpart `pivot_forward_m` ahead of the ankle; the pivot's floor position follows the scaled
    human foot through a dead band of `slide_tol_m` (no sliding below it), and the ankle target is placed so
    that the foot turns about the pivot, as a human foot turns on its heel or ball. Around a contact the
    planted pose's correction of the scaled target (a shift and a turn, taken at the contact's first or last
    frame) fades in and out (smoothstep) over `blend_frames`. Fading the correction rather than blending
    towards a still planted pose keeps the foot's own motion: a foot lifting off rises with the human's at
    once, where a blend towards the floor would hold it down and then snap it up (the jerk of a whole leg).
    """
    c = config.contact
    contacts = targets.contact
    pos, quat = targets.pos.copy(), targets.quat.copy()
    pw, ow = targets.position_weight.copy(), targets.orientation_weight.copy()
    pivot = np.zeros((len(pos), 2))
    T = len(pos)
    n = c.blend_frames
    for side, body in enumerate(c.robot):
        k = targets.bodies.index(body)
        joints = [human.index(j) for j in c.joints[side]]
        weight = np.zeros(T)
        shift = np.zeros((T, 3))  # planted minus scaled position, m
        turn = np.tile([1.0, 0.0, 0.0, 0.0], (T, 1))  # world rotation from scaled to planted orientation
        for a, b in _runs(contacts[:, side]):
            xy = human.joint_pos_w[a:b][:, joints, :2]
            travel = np.linalg.norm(xy - xy[:1], axis=-1).max(axis=0)
            # The first joint (the ankle, whose target the foot task tracks) unless another clearly stays put.
            j = int(np.argmin(travel)) if travel.min() + c.slide_tol_m < travel[0] else 0
            fwd = c.pivot_forward_m[j]
            # On the heel or a flat foot the sole lies flat; on the ball of the foot the heel is up as much as
            # the human's (its pitch is kept, its roll never: that would stand the foot on an edge).
            flat = _flat(quat[a:b, k]) if j == 0 else _yaw_pitch(quat[a:b, k])
            ahead = rot.quat_apply(flat, np.broadcast_to([fwd, 0.0, 0.0], (b - a, 3)))[:, :2]
            # The pivot moves exactly as the human's pivot joint does (at the root's scale), not as the scaled
            # target does: limbs and trunk scale differently, so a still human foot has a drifting target.
            # Its place is the one closest on average to the scaled target's pivot.
            scaled_pivot = pos[a:b, k, :2] + targets.scale.get(body, 1.0) * (xy[:, j] - xy[:, 0])
            follow = targets.scale["root"] * xy[:, j]
            offset = (scaled_pivot - follow).mean(axis=0)
            shift[a:b, :2] = _dead_band(follow + offset, c.slide_tol_m) - ahead - pos[a:b, k, :2]
            sole_z = rot.quat_apply(flat[:, None], np.broadcast_to(rest.sole, (b - a, *rest.sole.shape)))[..., 2]
            shift[a:b, 2] = -sole_z.min(axis=1) - pos[a:b, k, 2]
            turn[a:b] = rot.quat_mul(flat, rot.quat_conj(quat[a:b, k]))
            pivot[a:b, side] = fwd
            weight[a:b] = 1.0
            for i in range(1, n + 1):
                x = 1.0 - i / (n + 1)
                w = x * x * (3.0 - 2.0 * x)  # smoothstep: no velocity kink where the blend starts or ends
                for t, edge in ((a - i, a), (b - 1 + i, b - 1)):
                    if 0 <= t < T and w > weight[t]:
                        weight[t], shift[t], turn[t] = w, shift[edge], turn[edge]
        pos[:, k] += weight[:, None] * shift
        identity = np.broadcast_to([1.0, 0.0, 0.0, 0.0], turn.shape)
        quat[:, k] = rot.quat_mul(rot.quat_slerp(identity, turn, weight), quat[:, k])
        pw[:, k] = pw[:, k] + weight * (c.position_weight - pw[:, k])
        ow[:, k] = ow[:, k] + weight * (c.orientation_weight - ow[:, k])
    return targets.replace(pos=pos, quat=quat, position_weight=pw, orientation_weight=ow, pivot_m=pivot)


# --- IK -------------------------------------------------------------------------------------------------------


def _collision_geoms(model: mujoco.MjModel, bodies) -> list[int]:
    ids = {model.body(b).id for b in bodies}
    return [g for g in range(model.ngeom)
            if model.geom_bodyid[g] in ids and (model.geom_contype[g] or model.geom_conaffinity[g])]


class FloorLimit(mink.Limit):
    """Collision geoms stay at least `margin` (m) above the floor plane z = 0: a mink limit, linear in the step.

    Per solve, each geom whose lowest point is within `detection` of the margin contributes one row: that
    point may approach the margin by at most `gain` of the gap, and a point already below it must rise. The
    lowest point is exact (a sphere's bottom, else MuJoCo's plane distance, which for a mesh is its convex
    hull as in collisions), after a vectorised cull on oriented bounding boxes, so far geoms cost nothing.
    """

    def __init__(self, model: mujoco.MjModel, geoms, floor: int, margin: float = 0.0,
                 detection: float = 0.05, gain: float = 0.85):
        self.model = model
        self.geoms = np.asarray(geoms, dtype=np.int64)
        self.floor, self.margin, self.detection, self.gain = floor, margin, detection, gain
        self.sphere = model.geom_type[self.geoms] == mujoco.mjtGeom.mjGEOM_SPHERE
        self.radius = model.geom_size[self.geoms, 0]
        self.box_center = model.geom_aabb[self.geoms, :3]
        self.box_half = model.geom_aabb[self.geoms, 3:]
        self.body = model.geom_bodyid[self.geoms]
        self._jac = np.empty((3, model.nv))
        self._fromto = np.empty(6)

    def lowest_points(self, data: mujoco.MjData, horizon: float) -> list[tuple[int, np.ndarray]]:
        """(index into `geoms`, lowest point (3,)) of each geom reaching below z = `horizon`."""
        g = self.geoms
        up = data.geom_xmat[g, 6:9]  # third row of each rotation: the box axes' z components
        box_low = (data.geom_xpos[g, 2] + np.einsum("ij,ij->i", up, self.box_center)
                   - np.einsum("ij,ij->i", np.abs(up), self.box_half))
        out = []
        for i in np.flatnonzero(box_low < horizon).tolist():
            geom = int(g[i])
            if self.sphere[i]:
                point = data.geom_xpos[geom].copy()
                point[2] -= self.radius[i]
            else:
                mujoco.mj_geomDistance(self.model, data, self.floor, geom, horizon + 1.0, self._fromto)
                point = self._fromto[3:].copy()
            if point[2] < horizon:
                out.append((i, point))
        return out

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float) -> mink.Constraint:
        m, d = self.model, configuration.data
        near = self.lowest_points(d, self.margin + self.detection)
        if not near:
            return mink.Constraint()
        G = np.empty((len(near), m.nv))
        h = np.empty(len(near))
        for row, (i, point) in enumerate(near):
            mujoco.mj_jac(m, d, self._jac, None, point, int(self.body[i]))
            # z + J_z·Δq ≥ margin + (1 − gain)·(z − margin)  ⇔  −J_z·Δq ≤ gain·(z − margin)
            G[row] = -self._jac[2]
            h[row] = self.gain * (point[2] - self.margin)
        return mink.Constraint(G=G, h=h)


class SelfCollisionLimit(mink.CollisionAvoidanceLimit):
    """mink's geom-pair collision avoidance, with its pair filtering, rows and sign convention, but:

    - the bound is on the step: a pair at distance d may close by at most gain·(d − d_min) per solve. mink
      bounds it by gain·(d − d_min)/dt, which at 50 fps lets a pair close 42× its gap in one solve;
    - only pairs within detection range are measured (bounding spheres culled in one vectorised pass) and
      only their rows reach the QP, instead of one row per guarded pair, almost all unbounded;
    - `active` (pair indices) records them, so the retargeter can re-measure just those after a step.
    """

    def __init__(self, model: mujoco.MjModel, geom_pairs, gain: float, minimum_distance_from_collisions: float,
                 collision_detection_distance: float):
        super().__init__(model, geom_pairs, gain=gain,
                         minimum_distance_from_collisions=minimum_distance_from_collisions,
                         collision_detection_distance=collision_detection_distance)
        pairs = np.array(self.geom_id_pairs, dtype=np.int64).reshape(-1, 2)
        self.pair_a, self.pair_b = pairs[:, 0], pairs[:, 1]
        self._reach = (model.geom_rbound[self.pair_a] + model.geom_rbound[self.pair_b]
                       + collision_detection_distance) ** 2
        self.touch_reach = (model.geom_rbound[self.pair_a] + model.geom_rbound[self.pair_b]) ** 2
        self.active = np.zeros(0, dtype=np.int64)

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float) -> mink.Constraint:
        m, d = self.model, configuration.data
        diff = d.geom_xpos[self.pair_a] - d.geom_xpos[self.pair_b]
        near = np.flatnonzero(np.einsum("ij,ij->i", diff, diff) <= self._reach)
        rows, bounds, active = [], [], []
        dmax, dmin = self.collision_detection_distance, self.minimum_distance_from_collisions
        for i in near.tolist():
            ga, gb = int(self.pair_a[i]), int(self.pair_b[i])
            dist = mujoco.mj_geomDistance(m, d, ga, gb, dmax, self._fromto)
            if dist >= dmax:
                continue
            row = mink.limits.collision_avoidance_limit.compute_contact_normal_jacobian(
                m, d, ga, gb, self._fromto, self._normal, self._jac1, self._jac2)
            rows.append(-row if dist >= 0 else row)
            bounds.append(self.gain * (dist - dmin) if dist > dmin else 0.0)
            active.append(i)
        self.active = np.array(active, dtype=np.int64)
        if not rows:
            return mink.Constraint()
        return mink.Constraint(G=np.array(rows), h=np.array(bounds))


@dataclass(frozen=True)
class SolveStats:
    """iterations: (T,) solves per frame · seconds: wall time of the IK loop."""

    iterations: np.ndarray
    seconds: float


class Retargeter:
    """mink IK for one robot and one mapping config, reused across clips (one model, data and task set).

    Tasks: one `FrameTask` per mapped body plus a `PostureTask` towards the default pose. Limits, passed to
    `mink.solve_ik` by keyword: `ConfigurationLimit`, `VelocityLimit` on every hinge, `FloorLimit`, and (when
    `ik.self_collision`) a `SelfCollisionLimit` over the config's geom-group pairs.
    """

    def __init__(self, config: RetargetConfig, spec: RobotSpec | None = None):
        self.spec = spec or g1()
        check_config(config, self.spec)
        self.config = config
        self.model = build_kinematic_model(self.spec, floor=True)
        self.rest = robot_rest(self.model, self.spec)
        self.configuration = mink.Configuration(self.model)
        ik = config.ik
        # Bodies that only shape the targets (both weights zero, never a contact foot) get no task.
        self._task_cols = [k for k, b in enumerate(config.bodies)
                           if b.position_weight > 0 or b.orientation_weight > 0 or b.robot in config.contact.robot]
        self.tasks = [mink.FrameTask(config.bodies[k].robot, "body", position_cost=config.bodies[k].position_weight,
                                     orientation_cost=config.bodies[k].orientation_weight) for k in self._task_cols]
        # Per-dof posture cost (tangent space: 6 free-joint dofs, which PostureTask ignores, then the hinges).
        posture_cost = np.full(self.model.nv, ik.posture_weight)
        arm = [6 + i for i, n in enumerate(self.spec.joint_names) if "shoulder" in n or "elbow" in n]
        posture_cost[arm] = ik.arm_posture_weight
        self.posture = mink.PostureTask(self.model, cost=posture_cost)
        self.q_default = np.concatenate([[0.0, 0.0, self.spec.default_root_height, 1.0, 0.0, 0.0, 0.0],
                                         self.spec.default_dof_pos])
        self.posture.set_target(self.q_default)
        self._body_ids = np.array([self.model.body(config.bodies[k].robot).id for k in self._task_cols])
        floor = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        self.floor_limit = FloorLimit(self.model, _collision_geoms(self.model, self.spec.body_names), floor,
                                      margin=ik.floor_margin_m, detection=FLOOR_DETECTION_M)
        self.velocity_limit = mink.VelocityLimit(self.model, {j: ik.max_joint_speed for j in self.spec.joint_names})
        self.limits: list[mink.Limit] = [mink.ConfigurationLimit(self.model), self.velocity_limit, self.floor_limit]
        self._self_pairs = np.zeros((0, 2), dtype=np.int64)
        self.self_limit: SelfCollisionLimit | None = None
        if ik.self_collision and config.collision_pairs:
            g = {name: _collision_geoms(self.model, bodies) for name, bodies in config.collision_groups.items()}
            limit = SelfCollisionLimit(
                self.model, [(g[a], g[b]) for a, b in config.collision_pairs], gain=0.85,
                minimum_distance_from_collisions=ik.self_margin_m,
                collision_detection_distance=ik.self_margin_m + SELF_DETECTION_M)
            self.limits.append(limit)
            self.self_limit = limit
            self._self_pairs = np.array(limit.geom_id_pairs, dtype=np.int64).reshape(-1, 2)
        self._fromto = np.empty(6)
        # The current frame's target poses (wxyz_xyz) and costs of the tasked bodies; the tasks' targets are
        # views of the rows (set without `set_target`'s defensive copy: the buffer is ours).
        self._targets = np.tile([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], (len(self.tasks), 1))
        for task, row in zip(self.tasks, self._targets, strict=True):
            task.transform_target_to_world = mink.SE3(row)
        self._pw = np.array([t.cost[0] for t in self.tasks])
        self._ow = np.array([t.cost[3] for t in self.tasks])

    def _lift_above_floor(self) -> None:
        """Raise the robot if a geom ended a frame below the floor margin.

        The floor limit is a linearisation: a large rotation within one solve (an ankle at toe-off) can still
        carry a geom a few millimetres through the floor. Lifting the root by that depth fixes it exactly.
        """
        fl, d = self.floor_limit, self.configuration.data
        lowest = min((p[2] for _, p in fl.lowest_points(d, fl.margin)), default=fl.margin)
        if lowest < fl.margin:
            q = self.configuration.q.copy()
            q[2] += fl.margin - lowest
            self.configuration.update(q)

    def _any_self_penetration(self) -> bool:
        """Whether any guarded pair interpenetrates: every pair whose bounding spheres overlap is measured."""
        if self.self_limit is None:
            return False
        d, lim = self.configuration.data, self.self_limit
        diff = d.geom_xpos[lim.pair_a] - d.geom_xpos[lim.pair_b]
        near = np.flatnonzero(np.einsum("ij,ij->i", diff, diff) < lim.touch_reach)
        return any(mujoco.mj_geomDistance(self.model, d, int(lim.pair_a[i]), int(lim.pair_b[i]), 0.0,
                                          self._fromto) < 0.0 for i in near.tolist())

    def _undo_penetration(self, q_frame: np.ndarray) -> None:
        """Shorten this frame's motion from `q_frame` (the previous frame, free of contact) until no guarded pair
        interpenetrates. A pair that started outside the limit's detection range and crossed it within one
        fast solve is the only way one can, so this is rare."""
        if not self._any_self_penetration():
            return
        total = np.empty(self.model.nv)
        mujoco.mj_differentiatePos(self.model, total, 1.0, q_frame, self.configuration.q)
        q = np.empty(self.model.nq)
        for fraction in (0.5, 0.25, 0.125, 0.0):
            q[:] = q_frame
            mujoco.mj_integratePos(self.model, q, total, fraction)
            self.configuration.update(q)
            if not self._any_self_penetration():
                return

    def _self_penetrating(self) -> bool:
        """Whether a guarded geom pair interpenetrates at the current configuration.

        The collision limit is linear in the step; convex-hull distances of rotating meshes are not, so a
        fast wrist can still pass through the other one within a solve. Only the pairs that were within
        detection range at the last solve are measured: no other pair can have reached contact.
        """
        if self.self_limit is None:
            return False
        d = self.configuration.data
        pairs = self._self_pairs[self.self_limit.active]
        return any(mujoco.mj_geomDistance(self.model, d, int(a), int(b), 0.0, self._fromto) < 0.0
                   for a, b in pairs)

    def _set_frame(self, wxyz_xyz: np.ndarray, targets: Targets, t: int, weights_changed: bool) -> None:
        cols = self._task_cols
        # One copy into the buffer every task's target pose is a view of.
        self._targets[:] = wxyz_xyz[t, cols]
        if weights_changed:
            # Only the feet's weights change (easing in and out of contact); written straight into the
            # task's cost vector (position rows, then orientation rows), as `set_*_cost` would after checks.
            for i in np.flatnonzero((targets.position_weight[t, cols] != self._pw)
                                    | (targets.orientation_weight[t, cols] != self._ow)):
                self.tasks[i].cost[:3] = targets.position_weight[t, cols[i]]
                self.tasks[i].cost[3:] = targets.orientation_weight[t, cols[i]]
            self._pw = targets.position_weight[t, cols]
            self._ow = targets.orientation_weight[t, cols]

    def _error(self) -> float:
        """Weighted squared task error at the current configuration: Σ (w_p·‖Δp‖)² + (w_o·angle)², m and rad.

        The stopping rule's measure, vectorised over bodies from MuJoCo's body poses.
        """
        d = self.configuration.data
        dp = d.xpos[self._body_ids] - self._targets[:, 4:]
        dot = np.abs(np.einsum("ij,ij->i", d.xquat[self._body_ids], self._targets[:, :4]))
        angle = 2.0 * np.arccos(np.minimum(dot, 1.0))
        return float(np.sum(self._pw**2 * np.einsum("ij,ij->i", dp, dp)) + np.sum((self._ow * angle) ** 2))

    def _iterate(self, dt: float, max_iters: int, residual: float = 0.0, settle: bool = False) -> tuple[int, float]:
        """Solve the current frame with at most `max_iters` solves.

        Stopping rule on the weighted task error: stop once what this frame added to the error is down to
        `stop_tol` of it, i.e. the error is below r + stop_tol·(e₀ − r), with e₀ its value before the frame's
        first solve and r = `residual`, the previous frame's final error (what the robot could not reach there,
        which no solve here removes either: asking for stop_tol·e₀ spent a second solve on 38 % of the CMU
        frames and 76 % of the female clip's for ≤ 0.3 mm); once a solve removes less than `stop_tol` of what
        is left; or once it is below `stop_abs`. With `settle` (the first frame, from the default pose) only
        the last two count, with the tighter `SETTLE_TOL`: what the first frame leaves unsolved, the next ones
        would solve as a lurch. Returns the number of solves and the final error.
        """
        ik = self.config.ik
        cfg = self.configuration
        tasks = [*self.tasks, self.posture]
        err = err0 = self._error()
        q_frame = cfg.q.copy()
        moved = np.zeros(self.model.nv)
        for it in range(1, max_iters + 1):
            q = cfg.q.copy()
            # The joint speed limit holds per frame, not per solve: later solves get what is left of it (a
            # symmetric bound of v·dt − |moved| keeps the frame's total within ±v·dt). The first frame, which
            # starts from a guess rather than from motion, gets the full limit on every solve.
            vl = self.velocity_limit
            if not settle:
                mujoco.mj_differentiatePos(self.model, moved, dt, q_frame, q)
            vl.limit = np.maximum(ik.max_joint_speed - np.abs(moved[vl.indices]), 0.0)
            v = mink.solve_ik(cfg, tasks, dt, SOLVER, damping=ik.damping, limits=self.limits)
            cfg.integrate_inplace(v, dt)
            new = self._error()
            # A Gauss-Newton step can overshoot far from the solution (large rotations): halve it until the
            # error drops. Every shortened step stays inside the limits, which are linear in the step.
            for _ in range(3):
                if new <= err:
                    break
                v *= 0.5
                cfg.update(q)
                cfg.integrate_inplace(v, dt)
                new = self._error()
            for _ in range(3):
                if not self._self_penetrating():
                    break
                v *= 0.5
                cfg.update(q)
                cfg.integrate_inplace(v, dt)
                new = self._error()
            if new > err or self._self_penetrating():
                cfg.update(q)
                return it, err
            tol = SETTLE_TOL if settle else ik.stop_tol
            floor = min(residual, err0)
            if new < ik.stop_abs or (not settle and new < floor + tol * (err0 - floor)) or err - new < tol * err:
                return it, new
            err = new
        return max_iters, err

    def solve(self, targets: Targets, fps: float, settle_iters: int = 50) -> tuple[np.ndarray, SolveStats]:
        """qpos (T, 36) for the targets; frame 0 starts from the default pose under the first pelvis target
        and is solved to convergence (`settle_iters` solves at most), so the clip never depends on a guess."""
        T = len(targets.pos)
        dt = 1.0 / fps
        q0 = self.q_default.copy()
        root = targets.bodies.index(next(b.robot for b in self.config.bodies if b.anchor == "root"))
        q0[:2] = targets.pos[0, root, :2]
        q0[3:7] = _flat(targets.quat[0, root])
        self.configuration.update(q0)
        out = np.empty((T, self.model.nq))
        iters = np.zeros(T, dtype=np.int64)
        changed = np.ones(T, dtype=bool)
        changed[1:] = (np.any(targets.position_weight[1:] != targets.position_weight[:-1], axis=1)
                       | np.any(targets.orientation_weight[1:] != targets.orientation_weight[:-1], axis=1))
        start = time.perf_counter()
        wxyz_xyz = np.concatenate([targets.quat, targets.pos], axis=-1)
        residual = 0.0
        for t in range(T):
            self._set_frame(wxyz_xyz, targets, t, bool(changed[t]))
            q_frame = self.configuration.q.copy()
            iters[t], residual = (self._iterate(dt, settle_iters, settle=True) if t == 0
                                  else self._iterate(dt, self.config.ik.max_iters, residual))
            if t > 0:
                self._undo_penetration(q_frame)
            self._lift_above_floor()
            out[t] = self.configuration.q
        return out, SolveStats(iters, time.perf_counter() - start)


# --- report -------------------------------------------------------------------------------------------------


def _report_kinematics(model: mujoco.MjModel, qpos: np.ndarray, bodies, feet, forward: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One FK pass over the clip for the report: positions (T, K, 3) of `bodies`; the lowest point of each
    foot's collision geoms over the floor (T, 2) m; the world point `forward` (T, 2) m ahead of each foot
    body's origin along its x axis (T, 2, 3)."""
    data = mujoco.MjData(model)
    ids = [model.body(b).id for b in bodies]
    foot_ids = [model.body(f).id for f in feet]
    geoms = [_collision_geoms(model, [f]) for f in feet]
    T = len(qpos)
    pos, sole, pivot = np.empty((T, len(ids), 3)), np.empty((T, len(feet))), np.empty((T, len(feet), 3))
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        pos[t] = data.xpos[ids]
        for i, (b, gs) in enumerate(zip(foot_ids, geoms, strict=True)):
            sole[t, i] = min(data.geom_xpos[g, 2] - model.geom_rbound[g] for g in gs)
            pivot[t, i] = data.xpos[b] + data.xmat[b].reshape(3, 3)[:, 0] * forward[t, i]
    return pos, sole, pivot


def key_bodies(config: RetargetConfig, spec: RobotSpec) -> list[str]:
    """The robot's key bodies (HoloMotion's tracking set) that the config maps: where faithfulness is measured."""
    mapped = set(config.body_names())
    return [b for b in spec.key_bodies if b in mapped]


def retarget_report(rt: Retargeter, qpos: np.ndarray, scaled: Targets, planted: Targets, fps: float,
                    checker: ContactChecker, stats: SolveStats) -> dict:
    """Faithfulness and physical cleanliness of one retargeted clip (plain JSON types).

    Key-body errors are against the scaled human targets before feet are planted: what the human did, not
    what the contact handling asked for. Contact errors are over planted frames only.
    """
    spec, cfg = rt.spec, rt.config
    keys = key_bodies(cfg, spec)
    cols = [scaled.bodies.index(k) for k in keys]
    body_pos, sole, pivots = _report_kinematics(rt.model, qpos, keys, cfg.contact.robot, planted.pivot_m)
    err = np.linalg.norm(body_pos - scaled.pos[:, cols], axis=-1)
    T = len(qpos)
    dof = qpos[:, 7:]
    excess = np.maximum(spec.dof_lower - dof, dof - spec.dof_upper)
    scan = checker.scan(qpos)
    slide = []
    for side in range(2):
        for a, b in _runs(planted.contact[:, side]):
            xy = pivots[a:b, side, :2]
            slide.append(float(np.linalg.norm(xy - xy[0], axis=-1).max()))
    on = planted.contact
    dt = 1.0 / fps
    jerk = np.linalg.norm(np.diff(body_pos, n=3, axis=0), axis=-1) / dt**3 if T > 3 else np.zeros((1, len(keys)))
    joint_speed = np.abs(np.diff(dof, axis=0)).max() / dt if T > 1 else 0.0
    return {
        "frames": T,
        "fps": fps,
        "key_bodies": keys,
        "mean_err_mm": float(err.mean() * 1000),
        "max_err_mm": float(err.max() * 1000),
        "per_body_mean_err_mm": {k: round(float(e) * 1000, 2) for k, e in zip(keys, err.mean(axis=0), strict=True)},
        "contact_frames": [int(on[:, 0].sum()), int(on[:, 1].sum())],
        "contact_height_mean_mm": float(np.abs(sole[on]).mean() * 1000) if on.any() else 0.0,
        "contact_height_max_mm": float(np.abs(sole[on]).max() * 1000) if on.any() else 0.0,
        "contact_slide_max_mm": float(max(slide, default=0.0) * 1000),
        "limit_violations": int((excess > LIMIT_TOL_RAD).any(axis=1).sum()),
        "limit_worst_excess_rad": float(max(excess.max(), 0.0)),
        "max_penetration_m": float(scan.penetration_m.max()),
        "worst_penetration_frame": int(scan.penetration_m.argmax()),
        "self_collision_frames": int(scan.self_collision.sum()),
        "self_collision_first_frames": np.flatnonzero(scan.self_collision)[:10].tolist(),
        "self_collision_pairs": [list(p) for p in scan.self_pairs],
        "jerk_mean": float(jerk.mean()),
        "jerk_max": float(jerk.max()),
        "max_joint_speed": float(joint_speed),
        "iterations_mean": float(stats.iterations.mean()),
        "scale": {k: round(v, 4) if isinstance(v, float) else v for k, v in scaled.scale.items()},
    }


# --- clip level --------------------------------------------------------------------------------------------


# The modules a retargeted clip depends on besides its input file and its config.
_CODE_MODULES = ("holodata.retarget", "holodata.ingest.importer", "holodata.formats.human", "holodata.formats.smpl",
                 "holodata.formats.bvh")


def code_version() -> str:
    """holo's version plus a hash of the import and retarget modules: any change to the method (or to how raw
    files are imported) invalidates resumed outputs."""
    return stamps.code_version(*_CODE_MODULES)


@dataclass
class RetargetResult:
    """motion: the robot clip (report in `metadata['retarget']`) · targets: what the IK tracked · report ·
    ik_seconds: wall time of the IK loop (kept out of the report, so the same clip gives the same bytes)."""

    motion: RobotMotion
    targets: Targets
    report: dict
    ik_seconds: float


def drop_reference_frames(human: HumanMotion, max_speed_mps: float = MAX_HUMAN_SPEED_MPS,
                          max_frames: int = 3) -> tuple[HumanMotion, int]:
    """Drop leading frames that no body could leave in one frame time (a joint faster than `max_speed_mps`).

    Mocap exports often start with a T-pose reference frame (the CMU BVH conversions do): retargeted as
    motion it becomes a 30 m/s lunge into the first real pose. At most `max_frames` are dropped.
    """
    n = 0
    while n < max_frames and human.num_frames - n > 2:
        step = np.linalg.norm(human.joint_pos_w[n + 1] - human.joint_pos_w[n], axis=-1).max() * human.fps
        if step <= max_speed_mps:
            break
        n += 1
    if n == 0:
        return human, 0
    return replace(human, joint_pos_w=human.joint_pos_w[n:], joint_quat_w=human.joint_quat_w[n:]), n


def _cached_retargeter(config_path: str, robot_xml: str) -> tuple[Retargeter, ContactChecker]:
    """One Retargeter per process, config file content and robot: model building costs ~0.1 s per clip."""
    if not Path(config_path).is_file():
        raise HoloError(config_path, "retarget config not found")
    return _retargeter_for(config_path, sha256_file(config_path), robot_xml)


@functools.lru_cache(maxsize=4)
def _retargeter_for(config_path: str, config_sha256: str, robot_xml: str) -> tuple[Retargeter, ContactChecker]:
    spec = g1(robot_xml)
    config = load_config(config_path)
    if config.sha256 != config_sha256:
        raise HoloError(config_path, "changed while it was being read")
    return Retargeter(config, spec), ContactChecker(spec)


def retarget(human: HumanMotion, config: RetargetConfig | str | Path | None = None,
             spec: RobotSpec | None = None, retargeter: Retargeter | None = None,
             checker: ContactChecker | None = None, fps: float = DEFAULT_FPS) -> RetargetResult:
    """Retarget one human clip to the robot at `fps` (the report's control rate by default).

    `config`: a loaded config, a TOML path, or None for the packaged one of the motion's skeleton. Raises
    `HoloError` for clips of fewer than two frames, unknown skeletons without a config, and configs naming
    bodies or joints that do not exist.
    """
    src = human.metadata.get("source_file")
    if human.num_frames < 2:
        raise HoloError(src, f"a clip needs at least 2 frames to retarget, got {human.num_frames}")
    if retargeter is None:
        if isinstance(config, RetargetConfig):
            retargeter = Retargeter(config, spec)
        else:
            path = config if config is not None else config_path_for(human.skeleton)
            spec = spec or g1()
            retargeter, checker = _cached_retargeter(str(path), str(spec.xml_path))
    cfg = retargeter.config
    check_config(cfg, retargeter.spec, human)
    human, dropped = drop_reference_frames(human)
    h = resample(human, fps)
    if h.num_frames < 2:
        raise HoloError(src, f"clip is shorter than one frame at {fps:g} fps")
    scaled = build_targets(h, cfg, retargeter.rest)
    planted = plant_feet(scaled, h, cfg, retargeter.rest)
    qpos, stats = retargeter.solve(planted, fps)
    checker = checker or ContactChecker(retargeter.spec)
    report = retarget_report(retargeter, qpos, scaled, planted, fps, checker, stats)
    meta = {
        "source_file": str(src) if src else None,
        "source_sha256": human.metadata.get("source_sha256"),
        "skeleton": human.skeleton,
        "height_m": human.metadata.get("height_m"),
        "retarget_config": Path(cfg.path).name,
        "config_sha256": cfg.sha256,
        "code_version": code_version(),
        "retarget": {**report, "dropped_leading_frames": dropped},
    }
    quat = rot.quat_normalize(qpos[:, 3:7])
    motion = RobotMotion(float(fps), qpos[:, :3].copy(), quat, qpos[:, 7:].copy(), meta)
    return RetargetResult(motion, planted, report, stats.seconds)


# --- files ----------------------------------------------------------------------------------------------


def _stored_metadata(path: Path) -> dict | None:
    """The metadata JSON of an existing HoloMotion NPZ (reads that one member only), or None."""
    try:
        with zipfile.ZipFile(path) as zf, zf.open("metadata.npy") as f:
            return json.loads(np.lib.format.read_array(f, allow_pickle=False).item())
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None


def is_up_to_date(out: Path, input_sha256: str, config: RetargetConfig) -> bool:
    """Whether `out` was retargeted from the same input bytes, config bytes and code version."""
    meta = _stored_metadata(out) if out.is_file() else None
    return bool(meta) and (meta.get("input_sha256"), meta.get("config_sha256"), meta.get("code_version")) == (
        input_sha256, config.sha256, code_version())


def retarget_file(src: str | Path, out_dir: str | Path, config: str | Path | None = None,
                  robot_xml: str | None = None, resume: bool = True) -> dict:
    """Import `src` (HumanMotion NPZ, AMASS NPZ or BVH), retarget it and write `out_dir/<stem>.npz`.

    Returns a summary row (file, out, ok, skipped, frames, seconds and frames_per_s of the whole file,
    ik_frames_per_s of the IK loop alone (None when skipped), mean_err_mm, max_err_mm, limit_violations,
    max_penetration_m, self_collision_frames). With `resume`, an output made from the same input, config and
    code version is kept and reported as skipped. Bad input raises `HoloError` and writes
    nothing.
    """
    from holodata.formats.holonpz import write_holomotion_npz
    from holodata.ingest.importer import import_file

    src, out = Path(src), Path(out_dir) / f"{Path(src).stem}.npz"
    start = time.perf_counter()
    if not src.is_file():
        raise HoloError(src, "file not found")
    digest = sha256_file(src)
    human = import_file(src)
    cfg_path = Path(config) if config is not None else config_path_for(human.skeleton)
    spec = g1(robot_xml)
    retargeter, checker = _cached_retargeter(str(cfg_path), str(spec.xml_path))
    row = {"file": str(src), "out": str(out), "ok": True, "skipped": False}
    if resume and is_up_to_date(out, digest, retargeter.config):
        rep = _stored_metadata(out)["retarget"]
        seconds = time.perf_counter() - start
        return {**row, "skipped": True, **_summary(rep), "seconds": seconds, "frames_per_s": rep["frames"] / seconds,
                "ik_frames_per_s": None}
    result = retarget(human, retargeter=retargeter, checker=checker)
    motion = result.motion.replace(metadata={**result.motion.metadata, "input_sha256": digest})
    write_holomotion_npz(out, motion, spec)
    seconds = time.perf_counter() - start
    frames = result.report["frames"]
    return {**row, **_summary(result.report), "seconds": seconds, "frames_per_s": frames / seconds,
            "ik_frames_per_s": frames / result.ik_seconds if result.ik_seconds > 0 else None}


def _summary(report: dict) -> dict:
    keys = ("frames", "mean_err_mm", "max_err_mm", "limit_violations", "max_penetration_m",
            "self_collision_frames")
    return {k: report[k] for k in keys}
