"""Inverse dynamics of the G1 along a clip: could the robot physically perform it?

Pinocchio's RNEA (batched in C++) gives, per frame, the generalised forces that produce the clip's
accelerations: 6 base rows (the wrench the environment must apply to the pelvis) and 29 joint torques
that hold *if* that wrench really acted on the pelvis. The environment is a floor, so the wrench (F, M_O
about the world origin) is moved onto the feet that touch it and the leg torques are corrected by the
Jacobian transpose: τ_j ← τ_j − share_f · (a_j · M_O + (p_j × a_j) · F) for each leg joint j (world axis
a_j through p_j) above foot f.

Assumptions (documented for `holo score`):
- Floor plane z = 0, flat, rigid. Contact is decided from geometry only: a sole point (the 4 collision
  spheres of each ankle-roll link) supports when its lowest point is within the sole contact height
  (ScoreConfig: 2 cm); another collision geom touches when MuJoCo puts it within 1 cm of the floor.
  "Flying" means nothing within 5 cm. Contact forces themselves are unknown.
- With both feet down, the floor wrench is split by where the centre of pressure lies between the two sole
  centres (the usual ZMP-distribution approximation), force and moment in the same ratio.
- The floor pushes and never pulls (normal force ≥ 0), its tangential force stays within a Coulomb cone of
  friction coefficient μ (default 1.0), and the CoP (on z = 0) lies in the convex hull of the touching sole
  points. Each of these can be violated by a margin (`force_tol_frac` of body weight, `cop_margin_m`)
  before it counts: the margins absorb finite-difference noise.
- Frames where another body touches the floor (kneeling, lying) leave the leg torques undetermined, and
  frames whose CoP lies outside the feet have no feasible floor wrench at all; both are excluded from the
  leg-torque check (`leg_torque_valid`), not counted as feasible or infeasible (the latter are `cop_outside`).
  Waist, arm and wrist torques do not depend on the floor and are checked on every frame.
- Rigid bodies from the MJCF, armature = the peers' reflected rotor inertia; joint friction, damping and
  motor speed–torque curves are ignored, so torques are a lower bound of what the motors must give.
- Velocities and accelerations are finite differences at the clip's frame rate, smoothed with a Gaussian
  of `smooth_sigma_s`: second differences amplify noise by 1/dt², and 30→50 fps linear resampling turns
  smooth accelerations into spikes at the source knots.

Pinocchio conventions handled here: free-flyer q = (x, y, z, qx, qy, qz, qw, joints) and base velocity in
the *pelvis* frame, v = (Rᵀṗ, Rᵀω), with a = dv/dt of those components.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from holodata.core import rotations as rot
from holodata.core.errors import HoloError
from holodata.core.robot import RobotSpec, build_kinematic_model, g1
from holodata.formats.motion import RobotMotion

GRAVITY = 9.81

# Joint groups by name fragment, checked in order (wrist before arm: "wrist" joints are the arm's end).
JOINT_GROUPS = ("legs", "waist", "arms", "wrists")
_GROUP_WORDS = (("wrists", ("wrist",)), ("legs", ("hip", "knee", "ankle")), ("waist", ("waist",)),
                ("arms", ("shoulder", "elbow")))


def joint_groups(spec: RobotSpec) -> dict[str, np.ndarray]:
    """Group name → indices (into the 29 joints) of legs, waist, arms (shoulder, elbow) and wrists."""
    out: dict[str, list[int]] = {g: [] for g in JOINT_GROUPS}
    for j, name in enumerate(spec.joint_names):
        group = next(g for g, words in _GROUP_WORDS if any(w in name for w in words))
        out[group].append(j)
    return {g: np.array(ix, dtype=np.int64) for g, ix in out.items()}


@functools.lru_cache(maxsize=4)
def pinocchio_model(xml_path: str) -> pin.Model:
    """The G1 MJCF in pinocchio: its free joint becomes the free flyer (nq 36, nv 35), joints in MJCF order."""
    try:
        model = pin.buildModelFromMJCF(xml_path)
    except Exception as e:  # pinocchio raises plain RuntimeError/ValueError
        raise HoloError(xml_path, f"pinocchio cannot load the MJCF: {str(e).splitlines()[0]}") from None
    if (model.nq, model.nv) != (36, 35) or model.joints[1].shortname() != "JointModelFreeFlyer":
        raise HoloError(xml_path, f"expected a free-flyer G1 with nq 36, nv 35; pinocchio built nq {model.nq}, "
                        f"nv {model.nv}")
    return model


def gaussian_smooth(x: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Gaussian filter along axis 0 (edges padded with the end values); identity for sigma < 0.1 frame."""
    if sigma_frames < 0.1 or x.shape[0] < 3:
        return x
    r = int(np.ceil(3.0 * sigma_frames))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_frames) ** 2)
    k /= k.sum()
    pad = np.concatenate([np.repeat(x[:1], r, axis=0), x, np.repeat(x[-1:], r, axis=0)], axis=0)
    flat = pad.reshape(pad.shape[0], -1)
    out = np.empty((x.shape[0], flat.shape[1]))
    for c in range(flat.shape[1]):  # np.convolve is 1-D; columns are few (≤ 35)
        out[:, c] = np.convolve(flat[:, c], k, mode="valid")
    return out.reshape(x.shape)


def generalized_trajectory(motion: RobotMotion, smooth_sigma_s: float = 0.02
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pinocchio q (T, 36), v (T, 35), a (T, 35) of a clip.

    Base: position m, quaternion x y z w, velocity (Rᵀṗ, Rᵀω) in the pelvis frame, a = its time derivative;
    joints: rad, rad/s, rad/s². Derivatives are central differences, each smoothed by `smooth_sigma_s` (s).
    """
    dt = 1.0 / motion.fps
    sigma = smooth_sigma_s * motion.fps
    quat = rot.quat_normalize(motion.root_quat_w)
    q = np.concatenate([motion.root_pos_w, rot.wxyz_to_xyzw(quat), motion.dof_pos], axis=1)
    lin_w = rot.central_diff(motion.root_pos_w, dt)
    ang_w = rot.angular_velocity_world(quat, dt, "central")  # centred in time like lin_w, so v matches q
    inv = rot.quat_conj(quat)
    v = np.concatenate([rot.quat_apply(inv, lin_w), rot.quat_apply(inv, ang_w),
                        rot.central_diff(motion.dof_pos, dt)], axis=1)
    v = gaussian_smooth(v, sigma)
    a = gaussian_smooth(rot.central_diff(v, dt), sigma)
    return q, v, a


@dataclass(frozen=True)
class DynamicsResult:
    """Per-frame physical feasibility of a clip (T frames).

    tau: (T, 29) joint torques N·m with the floor wrench on the feet · torque_ratio: (T, 29) |tau|/limit ·
    leg_torque_valid: (T,) frames whose leg torques are determined: the feet alone push, CoP inside them ·
    force_w: (T, 3) N and moment_w: (T, 3) N·m about the world origin: the wrench the environment must
    apply · cop_xy: (T, 2) m centre of pressure on the floor (NaN where force_w z ≤ 0) ·
    pulling: (T,) needs a negative normal force while touching the floor · flying: (T,) needs a wrench while
    nothing is near the floor · slipping: (T,) tangential force outside the friction cone ·
    cop_outside: (T,) centre of pressure outside the support polygon of the touching sole points.
    """

    tau: np.ndarray
    torque_ratio: np.ndarray
    leg_torque_valid: np.ndarray
    force_w: np.ndarray
    moment_w: np.ndarray
    cop_xy: np.ndarray
    pulling: np.ndarray
    flying: np.ndarray
    slipping: np.ndarray
    cop_outside: np.ndarray


@dataclass(frozen=True)
class Support:
    """What touches the floor, per frame, from geometry.

    sole_points_w: (T, F, K, 3) world centres of the K sole spheres of each of F feet (m) ·
    sole_height: (T, F, K) height of each sphere's lowest point above the floor (m) ·
    sole_contact: (T, F, K) sphere within the contact height · other_contact: (T,) a non-foot geom touches
    the floor · near_floor: (T,) some geom is near enough to the floor that a contact cannot be ruled out.
    """

    sole_points_w: np.ndarray
    sole_height: np.ndarray
    sole_contact: np.ndarray
    other_contact: np.ndarray
    near_floor: np.ndarray


class InverseDynamics:
    """Batched RNEA of the G1 plus the floor-contact reasoning above. One instance serves many clips."""

    def __init__(self, spec: RobotSpec | None = None, mj_model=None):
        """`mj_model`: the robot's compiled MuJoCo model, read for the hinge axes (built when not given)."""
        self.spec = spec or g1()
        model = pinocchio_model(str(self.spec.xml_path)).copy()
        names = tuple(model.names[i] for i in range(2, model.njoints))
        if names != self.spec.joint_names:
            raise HoloError(self.spec.xml_path, "pinocchio's joint order differs from the MJCF hinge order")
        # The peers' reflected rotor inertias, not the MJCF's uniform placeholder.
        model.armature[6:] = self.spec.armature
        self.model = model
        self.mass = float(sum(inertia.mass for inertia in model.inertias))
        self.pool = pin.ModelPool(model, 1)
        groups = joint_groups(self.spec)
        legs = groups["legs"]
        # Leg chains: joints whose names start with the foot's side, in hip→ankle order.
        self.leg_chains = tuple(np.array([j for j in legs if self.spec.joint_names[j].startswith(side)])
                                for side in ("left", "right"))
        mj = mj_model if mj_model is not None else build_kinematic_model(self.spec, floor=False)
        # Each hinge's child body and its anchor and axis in that body's frame.
        self.joint_body = np.array([self.spec.body_index(mj.body(int(mj.joint(n).bodyid[0])).name)
                                    for n in self.spec.joint_names])
        self.joint_anchor = np.array([mj.joint(n).pos for n in self.spec.joint_names])
        self.joint_axis = np.array([mj.joint(n).axis for n in self.spec.joint_names])

    def rnea(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Generalised forces (T, 35): base wrench (force, moment) at the pelvis origin in the pelvis frame,
        then 29 joint torques, as if the environment acted on the pelvis. The loop runs in C++."""
        out = np.empty((self.model.nv, q.shape[0]), order="F")
        pin.rneaInParallel(1, self.pool, np.asfortranarray(q.T), np.asfortranarray(v.T),
                           np.asfortranarray(a.T), out)
        return out.T

    def analyse(self, motion: RobotMotion, body_pos_w: np.ndarray, body_rot_w: np.ndarray, support: Support,
                smooth_sigma_s: float = 0.02, friction: float = 1.0, cop_margin_m: float = 0.03,
                force_tol_frac: float = 0.2) -> DynamicsResult:
        """Feasibility of one clip. body_pos_w (T, B, 3) m and body_rot_w (T, B, 3, 3): FK of the clip in MJCF
        body order (pelvis first).

        `force_tol_frac` × m·g is the force below which a needed pull or a wrench in flight is taken as
        finite-difference noise; `cop_margin_m` widens the support polygon for the same reason.
        """
        q, v, a = generalized_trajectory(motion, smooth_sigma_s)
        gen = self.rnea(q, v, a)
        R = body_rot_w[:, 0]  # the pelvis carries the free joint
        force = (R @ gen[:, 0:3, None])[..., 0]
        moment = (R @ gen[:, 3:6, None])[..., 0] + _cross(motion.root_pos_w, force)
        fz = force[:, 2]
        tol = force_tol_frac * self.mass * GRAVITY

        with np.errstate(divide="ignore", invalid="ignore"):
            cop = np.where((fz > 0)[:, None], np.stack([-moment[:, 1], moment[:, 0]], -1) / fz[:, None], np.nan)
        foot_down = support.sole_contact.any(axis=2)  # (T, F)
        touching = foot_down.any(axis=1) | support.other_contact
        pulling = touching & (fz < -tol)
        flying = ~(touching | support.near_floor) & (_norm(force) > tol)
        slipping = touching & (_norm(force[:, :2]) > friction * np.maximum(fz, 0.0) + tol)
        feet_only = foot_down.any(axis=1) & ~support.other_contact
        cop_outside = feet_only & (fz > tol) & _outside_polygon(
            np.nan_to_num(cop), support.sole_points_w[..., :2], support.sole_contact, cop_margin_m)
        # Leg torques are only meaningful where a floor could supply the wrench: with the CoP outside the feet
        # the ankles would have to make up the missing moment, which is the balance defect `cop_outside`
        # already names, not a motor limit. Waist and arm torques do not depend on the floor.
        leg_valid = feet_only & (fz > tol) & ~cop_outside

        tau = gen[:, 6:].copy()
        share = _foot_shares(cop, support.sole_points_w.mean(axis=2), foot_down)
        # (Jᵀ W)_j for a hinge with world axis a through anchor p and a wrench (F, M_O about the origin) on a
        # body below it: a·M_O + (p × a)·F, i.e. the axis's Plücker line against the wrench. Each foot takes
        # its share of the whole floor wrench.
        legs = np.concatenate(self.leg_chains)
        Rj = body_rot_w[:, self.joint_body[legs]]  # (T, 12, 3, 3)
        axis = (Rj @ self.joint_axis[legs, :, None])[..., 0]
        anchor = body_pos_w[:, self.joint_body[legs]] + (Rj @ self.joint_anchor[legs, :, None])[..., 0]
        jtw = (axis @ moment[:, :, None])[..., 0] + (_cross(anchor, axis) @ force[:, :, None])[..., 0]
        side = np.concatenate([np.full(len(c), f) for f, c in enumerate(self.leg_chains)])
        tau[:, legs] -= share[:, side] * jtw
        ratio = np.abs(tau) / self.spec.effort_limit
        return DynamicsResult(tau=tau, torque_ratio=ratio, leg_torque_valid=leg_valid, force_w=force,
                              moment_w=moment, cop_xy=cop, pulling=pulling, flying=flying, slipping=slipping,
                              cop_outside=cop_outside)



def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b over the last axis (broadcast); np.cross's generic path costs several times more here."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("...k,...k->...", x, x))


def _foot_shares(cop: np.ndarray, centres: np.ndarray, down: np.ndarray) -> np.ndarray:
    """(T, 2) share of the floor wrench each foot carries: all on a lone support foot; with both down, by
    where the centre of pressure projects on the segment between the sole centres."""
    seg = centres[:, 1, :2] - centres[:, 0, :2]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.einsum("tk,tk->t", np.nan_to_num(cop) - centres[:, 0, :2], seg) / np.einsum("tk,tk->t", seg, seg)
    s = np.clip(np.nan_to_num(s, nan=0.5), 0.0, 1.0)
    both = down[:, 0] & down[:, 1]
    right = np.where(both, s, down[:, 1].astype(float))
    left = np.where(both, 1.0 - s, down[:, 0].astype(float))
    return np.stack([left, right], axis=1)


def _outside_polygon(p: np.ndarray, points: np.ndarray, mask: np.ndarray, margin: float) -> np.ndarray:
    """(T,) whether p (T, 2) lies farther than `margin` outside the convex hull of the masked points.

    points: (T, F, K, 2), mask: (T, F, K). p is outside the hull iff the directions from p to the points
    leave an angular gap wider than π; its distance to the hull is then the smallest distance to a segment
    between two of the points (hull edges are among them, inner chords are farther).
    """
    T = p.shape[0]
    pts = points.reshape(T, -1, 2)
    m = mask.reshape(T, -1)
    n = m.sum(axis=1)
    rel = pts - p[:, None]
    ang = np.sort(np.where(m, np.arctan2(rel[..., 1], rel[..., 0]), np.inf), axis=1)
    k = np.arange(ang.shape[1] - 1)
    with np.errstate(invalid="ignore"):
        gaps = np.where(k[None] < (n - 1)[:, None], np.diff(ang, axis=1), 0.0)
    some = n > 0
    last = np.where(some, np.take_along_axis(ang, np.maximum(n - 1, 0)[:, None], axis=1)[:, 0], 0.0)
    wrap = np.where(some, ang[:, 0], 0.0) + 2.0 * np.pi - last
    outside = (np.maximum(gaps.max(axis=1, initial=0.0), wrap) > np.pi + 1e-9) & some

    # Distances only where p is outside (most frames are inside).
    o = np.flatnonzero(outside)
    i, j = np.triu_indices(pts.shape[1])
    a, b, q = pts[o][:, i], pts[o][:, j], p[o][:, None]
    ab = b - a
    s = np.clip(np.einsum("tpk,tpk->tp", q - a, ab) / np.maximum(np.einsum("tpk,tpk->tp", ab, ab), 1e-12), 0.0, 1.0)
    dist = _norm(q - (a + s[..., None] * ab))
    nearest = np.where(m[o][:, i] & m[o][:, j], dist, np.inf).min(axis=1, initial=np.inf)
    outside[o] = nearest > margin
    return outside
