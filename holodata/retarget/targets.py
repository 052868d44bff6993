"""Per-frame IK targets from a human clip: scaled bodies, detected foot contacts and planted feet."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from holodata.core import rotations as rot
from holodata.formats.human import HumanMotion
from holodata.retarget.config import ContactSettings, RetargetConfig
from holodata.retarget.rest import RobotRest, align_quat, human_rest_positions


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
            a = rot.quat_mul(align_quat(d_robot, hrest[idx[c]] - hrest[idx[b.robot]]), a)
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
    position_weight = np.broadcast_to([b.position_weight for b in config.bodies], (T, K)).copy()
    orientation_weight = np.broadcast_to([b.orientation_weight for b in config.bodies], (T, K)).copy()
    return Targets(config.body_names(), pos, quat, position_weight, orientation_weight, contacts, np.zeros((T, 2)),
                   scales)


def true_runs(mask: np.ndarray) -> list[tuple[int, int]]:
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
        for a, b in true_runs(~mask):
            if 0 < a and b < len(mask) and b - a < contact.min_frames:
                mask[a:b] = True
        for a, b in true_runs(mask):
            if b - a < contact.min_frames:
                mask[a:b] = False
        out[:, side] = mask
    return out


def heading_only(q: np.ndarray) -> np.ndarray:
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
    position_weight, orientation_weight = targets.position_weight.copy(), targets.orientation_weight.copy()
    pivot = np.zeros((len(pos), 2))
    T = len(pos)
    n = c.blend_frames
    for side, body in enumerate(c.robot):
        k = targets.bodies.index(body)
        joints = [human.index(j) for j in c.joints[side]]
        weight = np.zeros(T)
        shift = np.zeros((T, 3))  # planted minus scaled position, m
        turn = np.tile([1.0, 0.0, 0.0, 0.0], (T, 1))  # world rotation from scaled to planted orientation
        for a, b in true_runs(contacts[:, side]):
            xy = human.joint_pos_w[a:b][:, joints, :2]
            travel = np.linalg.norm(xy - xy[:1], axis=-1).max(axis=0)
            # The first joint (the ankle, whose target the foot task tracks) unless another clearly stays put.
            j = int(np.argmin(travel)) if travel.min() + c.slide_tol_m < travel[0] else 0
            fwd = c.pivot_forward_m[j]
            # On the heel or a flat foot the sole lies flat; on the ball of the foot the heel is up as much as
            # the human's (its pitch is kept, its roll never: that would stand the foot on an edge).
            flat = heading_only(quat[a:b, k]) if j == 0 else _yaw_pitch(quat[a:b, k])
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
        position_weight[:, k] += weight * (c.position_weight - position_weight[:, k])
        orientation_weight[:, k] += weight * (c.orientation_weight - orientation_weight[:, k])
    return replace(targets, pos=pos, quat=quat, position_weight=position_weight,
                   orientation_weight=orientation_weight, pivot_m=pivot)
