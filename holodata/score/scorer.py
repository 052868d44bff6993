"""Per-clip quality scores, a composite score in [0, 1] and an accept / warn / reject decision with reasons.

Kinematic scores follow the peers' public filters: HoloMotion's (root speed, root angular speed,
root height drift, jerk) and ProtoMotions' (body below the floor, body and joint speed, floating), plus
foot skating, joint limits, collision-geom penetration and self-collision. Physical scores come from
inverse dynamics (`holodata.score.dynamics`): joint torques against the effort limits per joint group, and
frames that need a pulling floor, a wrench in flight, friction beyond the cone or a centre of pressure
outside the feet.

Every thresholded score has a `(warn, reject)` pair in `ScoreConfig` under the score's own name; a value
at or above `reject` rejects the clip, at or above `warn` warns, and the reason names the score. The
composite is the geometric mean over thresholded scores of max(0, 1 − (value / reject)²): 1 for a clip
far from every limit, 0 as soon as one limit is reached.

Robot clips (`RobotMotion`) get every score. Human clips (anything with `joint_pos_w` (T, J, 3) and
`joint_quat_w` (T, J, 4), such as `holodata.formats.human.HumanMotion`) get the kinematic ones computed on joint
centres; the robot-only scores are NaN there and not checked.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from holodata.core import rotations as rot
from holodata.core.config import dataclass_from_toml
from holodata.core.contacts import ContactChecker
from holodata.core.errors import HoloError
from holodata.core.robot import RobotSpec, g1
from holodata.formats.motion import RobotMotion, interp_frames, resample_times
from holodata.score.dynamics import JOINT_GROUPS, DynamicsResult, InverseDynamics, Support, joint_groups

DECISIONS = ("accept", "warn", "reject")


@dataclass(frozen=True)
class ScoreConfig:
    """Thresholds as (warn, reject) pairs named after the score they apply to; SI units.

    Reject values that come from a peer say so; warn values are ours (about half the reject value, or
    what clean real clips stay below: the walk, dance and fall clips of Unitree's LAFAN1 retargeting dataset
    for the G1).
    """

    # HoloMotion's kinematic filter: reject above 10 m/s, 20 rad/s, 2 m drift.
    root_speed_max: tuple[float, float] = (6.0, 10.0)
    root_ang_speed_max: tuple[float, float] = (10.0, 20.0)
    root_z_drift_max: tuple[float, float] = (1.0, 2.0)
    # Root jerk: HoloMotion excludes above 2000 m/s³; we warn there and reject above 5000, because one
    # popped frame spoils a frame, not a clip: the real fall clip has a 6 cm root jump at 66.5 s (jerk 4200).
    jerk_max: tuple[float, float] = (2000.0, 5000.0)
    # Finite-difference jerk of the same noise grows as 1/dt³, so it is measured at this rate (clips at
    # another rate, such as 120 fps mocap, are linearly resampled for it), the rate the peers filter at.
    jerk_fps: float = 50.0
    # ProtoMotions' filter: a body origin below −0.05 m, body speed 15 m/s, joint speed 40 rad/s,
    # the lowest body 0.2 m above the floor for 1 s.
    # ProtoMotions rejects at 5 cm; we warn there and reject at 15 cm, because the real fall clip's pelvis
    # sinks 6 cm while lying (a retargeting offset, not an unusable motion).
    body_below_floor_m: tuple[float, float] = (0.05, 0.15)
    body_speed_max: tuple[float, float] = (8.0, 15.0)
    joint_speed_max: tuple[float, float] = (20.0, 40.0)
    # Joint acceleration outliers (second differences): ours; the clean dance reaches 1600 rad/s², a one-frame
    # glitch of δ rad gives 2δ/dt² (0.5 rad → 5000 at 50 fps).
    joint_acc_max: tuple[float, float] = (2500.0, 10000.0)
    float_time_max_s: tuple[float, float] = (0.5, 1.0)
    float_height_m: float = 0.2
    # Foot skating as in motion-generation evaluations: contact = height < 5 cm in two consecutive frames,
    # skate = horizontal speed > 0.5 m/s there; the 5 cm is for human foot joints, which sit a few cm above
    # the floor. A robot foot's height is its lowest sole point, exact geometry, so its contact height is
    # 2 cm. The clean real clips skate in 10–18 % of foot-frames (retargeted feet skim the floor), so the
    # ratio thresholds (ours) sit above that.
    skate_ratio: tuple[float, float] = (0.25, 0.5)
    contact_height_m: float = 0.05
    sole_contact_height_m: float = 0.02
    skate_speed: float = 0.5
    # A non-foot collision geom this close to the floor touches it (kneeling, lying, hands down); with no
    # geom within `near_floor_m` the robot is airborne for the flying check.
    floor_touch_m: float = 0.01
    near_floor_m: float = 0.05
    # Collision geoms below the floor. The real fall clip sinks 12 cm while lying on its back: a defect of
    # that retargeting (warned), but the motion itself is usable, so rejection starts deeper.
    penetration_max_m: tuple[float, float] = (0.03, 0.2)
    joint_limit_excess_max: tuple[float, float] = (0.01, 0.1)
    limit_tol_rad: float = 1e-3
    # Arms brushing the thighs put the real walk clip at ~16 % self-collision frames: warn, and reject only
    # when the robot is interpenetrating for most of the clip.
    self_collision_ratio: tuple[float, float] = (0.05, 0.5)
    # Inverse dynamics. Share of frames with a joint torque beyond its effort limit, per group: the clean
    # real clips reach 2–6 % at the ankles (their CoP sits at the toe or heel edge), so warn at 8 %.
    torque_exceed_legs: tuple[float, float] = (0.08, 0.25)
    torque_exceed_waist: tuple[float, float] = (0.02, 0.1)
    torque_exceed_arms: tuple[float, float] = (0.02, 0.1)
    torque_exceed_wrists: tuple[float, float] = (0.02, 0.1)
    # Seconds needing a pulling floor, a wrench while nothing is near the floor, or friction above `friction`:
    # events, so counted in time whatever the clip length.
    pulling_s: tuple[float, float] = (0.1, 0.3)
    flying_s: tuple[float, float] = (0.1, 0.3)
    slipping_s: tuple[float, float] = (0.3, 1.5)
    # Share of frames with the CoP outside the touching soles. Kinematic retargets are not balanced for the
    # G1's small feet: the clean real clips sit at 23–51 %, so this one only warns (a tracking policy
    # balances on its own); reject is for clips that are nowhere near balanced.
    cop_outside_ratio: tuple[float, float] = (0.6, 0.9)
    friction: float = 1.0
    cop_margin_m: float = 0.03
    force_tol_frac: float = 0.2
    smooth_sigma_s: float = 0.02
    min_duration_s: float = 0.5
    dynamics: bool = True

    def __post_init__(self):
        for key, (warn, reject) in self.thresholds().items():
            if warn > reject:
                raise HoloError(None, f"{key} must be [warn, reject] with warn ≤ reject, got [{warn}, {reject}]")

    def thresholds(self) -> dict[str, tuple[float, float]]:
        """Score name → (warn, reject), for every thresholded score."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if isinstance(getattr(self, f.name), tuple)}

    @classmethod
    def from_toml(cls, path: str | Path) -> ScoreConfig:
        """Load a TOML file whose top-level keys are field names; pairs are written `[warn, reject]`."""
        return dataclass_from_toml(cls, path)


@dataclass(frozen=True)
class ClipScore:
    """The verdict on one clip: `scores` maps score name → value (NaN where not applicable)."""

    file: str
    decision: str
    reasons: tuple[str, ...]
    score: float
    scores: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"file": self.file, "decision": self.decision, "reasons": list(self.reasons), "score": self.score,
                **self.scores}


def decide(scores: dict[str, float], config: ScoreConfig) -> tuple[str, tuple[str, ...], float]:
    """(decision, reasons, composite score) from named scores and the config's thresholds."""
    reasons: list[str] = []
    decision = 0
    parts = []
    if not scores.get("finite", 1.0):
        return "reject", ("finite: NaN or Inf in the motion",), 0.0
    if scores["duration_s"] < config.min_duration_s:
        reasons.append(f"duration_s: {scores['duration_s']:.2f} s < {config.min_duration_s} (reject)")
        decision = 2
    for name, (warn, reject) in config.thresholds().items():
        x = scores.get(name, math.nan)
        if math.isnan(x):
            continue
        parts.append(max(0.0, 1.0 - (x / reject) ** 2) if reject > 0 else float(x <= 0))
        if x >= reject:
            reasons.append(f"{name}: {x:.3g} ≥ {reject:g} (reject)")
            decision = 2
        elif x >= warn:
            reasons.append(f"{name}: {x:.3g} ≥ {warn:g} (warn)")
            decision = max(decision, 1)
    composite = float(np.prod(parts) ** (1.0 / len(parts))) if parts else 0.0
    return DECISIONS[decision], tuple(reasons), 0.0 if decision == 2 else composite


def reason_names(reasons) -> set[str]:
    """The score names a list of reasons refers to (the text before each colon)."""
    return {r.split(":", 1)[0] for r in reasons}


# ---------------------------------------------------------------------------------------------- kinematics


def longest_run(mask: np.ndarray) -> int:
    """Length of the longest run of True in a (T,) boolean array."""
    if not mask.any():
        return 0
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return int((edges[1::2] - edges[::2]).max())


def jerk(pos: np.ndarray, dt: float) -> np.ndarray:
    """(T−4, P) jerk magnitudes m/s³ of point tracks pos (T, P, 3): ‖Δ²v‖/dt² with v central differences,
    HoloMotion's definition. Empty for clips under 5 frames."""
    if pos.shape[0] < 5:
        return np.zeros((0, pos.shape[1]))
    v = (pos[2:] - pos[:-2]) / (2.0 * dt)
    d2 = v[2:] - 2.0 * v[1:-1] + v[:-2]
    return np.sqrt(np.einsum("...k,...k->...", d2, d2)) / dt**2


def skate_ratio(foot_pos: np.ndarray, dt: float, height: float, speed: float) -> float:
    """Share of foot-frames in contact (height < `height` in this and the previous frame) whose horizontal
    speed exceeds `speed`, over all foot-frames. foot_pos: (T, F, 3) world, m (the foot's lowest point)."""
    if foot_pos.shape[0] < 2:
        return 0.0
    low = foot_pos[..., 2] < height
    contact = low[1:] & low[:-1]
    v_xy = np.linalg.norm(foot_pos[1:, :, :2] - foot_pos[:-1, :, :2], axis=-1) / dt
    return float((contact & (v_xy > speed)).sum() / contact.size)


def kinematic_scores(fps: float, root_pos: np.ndarray, root_quat: np.ndarray, points: np.ndarray,
                     foot_pos: np.ndarray, contact_height: float, config: ScoreConfig) -> dict[str, float]:
    """Scores any skeleton shares. root_pos (T, 3), root_quat (T, 4) wxyz, points (T, P, 3) body or joint
    positions, foot_pos (T, F, 3) foot points whose height decides contact below `contact_height` (m);
    world frame, floor z = 0.

    `jerk_*` is the root's, as HoloMotion's filter (whose other terms are all root terms) thresholds it;
    `body_jerk_*` covers every point and is reported unthresholded: heel strikes of clean walking reach
    ~2700 m/s³ at the ankles at 50 fps, far above 2000.
    """
    dt = 1.0 / fps
    T = root_pos.shape[0]
    root_vel = rot.central_diff(root_pos, dt)
    # Central, like the linear speeds beside it (the thresholds were set on it): a score measures the motion.
    root_ang = rot.angular_velocity_world(rot.quat_normalize(root_quat), dt, "central")
    body_vel = rot.central_diff(points, dt)
    body_speed = np.sqrt(np.einsum("tpk,tpk->tp", body_vel, body_vel))
    if abs(fps - config.jerk_fps) > 1e-6:
        i0, i1, w = interp_frames(resample_times(T, fps, config.jerk_fps), fps, T)
        at_rate = lambda x: x[i0] + (x[i1] - x[i0]) * w.reshape(-1, *([1] * (x.ndim - 1)))  # noqa: E731
        jerk_root, jerk_points, jerk_dt = at_rate(root_pos), at_rate(points), 1.0 / config.jerk_fps
    else:
        jerk_root, jerk_points, jerk_dt = root_pos, points, dt
    enough = jerk_root.shape[0] >= 5
    root_jerk = jerk(jerk_root[:, None], jerk_dt)[:, 0] if enough else np.zeros(1)
    body_jerk = jerk(jerk_points, jerk_dt).max(axis=1) if enough else np.zeros(1)
    lowest = points[..., 2].min(axis=1)
    return {
        "frames": float(T),
        "duration_s": T / fps,
        "root_speed_max": float(np.linalg.norm(root_vel, axis=1).max()),
        "root_ang_speed_max": float(np.linalg.norm(root_ang, axis=1).max()),
        "root_z_drift_max": float(np.abs(root_pos[:, 2] - root_pos[0, 2]).max()),
        "jerk_max": float(root_jerk.max()),
        "jerk_p99": float(np.percentile(root_jerk, 99)),
        "body_jerk_max": float(body_jerk.max()),
        "body_jerk_p99": float(np.percentile(body_jerk, 99)),
        "body_speed_max": float(body_speed.max()),
        "body_below_floor_m": float(max(0.0, -lowest.min())),
        "float_time_max_s": longest_run(lowest > config.float_height_m) * dt,
        "skate_ratio": skate_ratio(foot_pos, dt, contact_height, config.skate_speed),
    }


# ---------------------------------------------------------------------------------------------- robot pass


@dataclass(frozen=True)
class Contacts:
    """The contacts behind a pass's per-frame flags, one row per contact that counts (N rows).

    frame: (N,) frame index · pos_w: (N, 3) world contact point, m · depth_m: (N,) how far the geoms
    interpenetrate (> 0) · bodies: (N, 2) spec body indices of the two geoms' bodies (−1 for the floor) ·
    floor: (N,) a collision geom below the floor (`RobotPass.penetration_m`), else a self-collision
    (`RobotPass.self_collision`).
    """

    frame: np.ndarray
    pos_w: np.ndarray
    depth_m: np.ndarray
    bodies: np.ndarray
    floor: np.ndarray


@dataclass(frozen=True)
class RobotPass:
    """One MuJoCo pass over a clip: FK body_pos (T, B, 3) m and body_rot (T, B, 3, 3) world rotation matrices
    in spec body order, plus the per-frame floor and self contacts below (and, when asked for, each contact
    behind them)."""

    body_pos: np.ndarray
    body_rot: np.ndarray
    penetration_m: np.ndarray  # (T,) deepest collision geom below the floor, ≥ 0
    self_collision: np.ndarray  # (T,) bool
    other_contact: np.ndarray  # (T,) a non-foot geom within `floor_touch_m` of the floor
    near_floor: np.ndarray  # (T,) a non-foot geom within `near_floor_m` of the floor
    contacts: Contacts | None = None


@dataclass(frozen=True)
class RobotFrames:
    """What scoring a robot clip finds frame by frame: the MuJoCo pass (with its contacts), what touches the
    floor, and the inverse dynamics (None when `ScoreConfig.dynamics` is off). `torque_judged`: (T, 29)
    whether each joint torque is checked against its limit in that frame (leg torques only where the floor
    alone can supply the wrench: `DynamicsResult.leg_torque_valid`)."""

    robot: RobotPass
    support: Support
    dynamics: DynamicsResult | None
    torque_judged: np.ndarray | None


class Scorer:
    """Scores many clips with one set of MuJoCo and pinocchio models."""

    def __init__(self, spec: RobotSpec | None = None, config: ScoreConfig | None = None):
        self.spec = spec or g1()
        self.config = config or ScoreConfig()
        # ContactChecker's model and tolerances, driven by our own loop: its `scan` plus a separate FK
        # pass would run kinematics twice, and kinematics + collision is most of the scoring time.
        self.contacts = ContactChecker(self.spec)
        m = self.contacts.model
        # A floor margin makes MuJoCo report geoms *near* the floor too, so support comes from geometry.
        # (MuJoCo honours it for the mesh geoms; the sole spheres' heights are computed directly instead.)
        m.geom_margin[self.contacts.floor] = max(self.config.near_floor_m, self.config.floor_touch_m)
        self._bodies = np.array([m.body(n).id for n in self.spec.body_names])
        # MuJoCo body id → spec body index (−1: world, which holds the floor).
        self._spec_body = np.full(m.nbody, -1, dtype=np.int64)
        self._spec_body[self._bodies] = np.arange(len(self._bodies))
        foot_ids = {m.body(n).id for n in self.spec.foot_bodies}
        self._foot_geom = np.isin(m.geom_bodyid, list(foot_ids))
        # Sole points: the sphere collision geoms of each foot, (F, K) geom ids, local offsets (F, K, 3).
        soles = [[g for g in range(m.ngeom) if m.geom_bodyid[g] == m.body(n).id
                  and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE] for n in self.spec.foot_bodies]
        if not soles[0] or len(soles[0]) != len(soles[1]):
            raise HoloError(self.spec.xml_path, "expected the same number of sole spheres on each foot")
        self._foot_body = self.spec.body_indices(self.spec.foot_bodies)
        self._sole_local = np.array([[m.geom_pos[g] for g in side] for side in soles])
        self._sole_radius = np.array([[m.geom_size[g, 0] for g in side] for side in soles])
        self.groups = joint_groups(self.spec)
        self.dynamics = InverseDynamics(self.spec, m) if self.config.dynamics else None

    def robot_pass(self, qpos: np.ndarray, contacts: bool = False) -> RobotPass:
        """qpos: (T, 36) MuJoCo order → FK and contacts of every frame; `contacts`: also each contact behind the
        floor and self-collision flags (`Contacts`), with its point (the viewer draws them)."""
        m, d = self.contacts.model, self.contacts.data
        T = qpos.shape[0]
        pos = np.empty((T, m.nbody, 3))
        # Rotation matrices, not quaternions: MuJoCo has them already, and numpy would pay more to convert.
        mat = np.empty((T, m.nbody, 9))
        counts = np.zeros(T, dtype=np.int64)
        dists, geoms, points = [], [], []
        kin, col = mujoco.mj_kinematics, mujoco.mj_collision
        # MjData's arrays are views of fixed buffers: bind them once, the per-frame Python cost is the budget.
        d_qpos, d_xpos, d_xmat = d.qpos, d.xpos, d.xmat
        for t in range(T):
            d_qpos[:] = qpos[t]
            kin(m, d)
            col(m, d)
            pos[t] = d_xpos
            mat[t] = d_xmat
            n = d.ncon
            if n:
                counts[t] = n
                c = d.contact
                dists.append(c.dist.copy())
                geoms.append(c.geom.copy())
                if contacts:
                    points.append(c.pos.copy())
        pen = np.zeros(T)
        selfc = np.zeros(T, dtype=bool)
        other = np.zeros(T, dtype=bool)
        near = np.zeros(T, dtype=bool)
        listed = None
        if dists:
            frame = np.repeat(np.arange(T), counts)
            dist = np.concatenate(dists)
            geom = np.concatenate(geoms)
            floor = self.contacts.floor
            on_floor = (geom == floor).any(axis=1)
            robot_geom = np.where(geom[:, 0] == floor, geom[:, 1], geom[:, 0])
            # Contacts come frame by frame, so a per-frame minimum is a reduceat over each frame's first one.
            has = np.flatnonzero(counts)
            starts = np.concatenate([[0], np.cumsum(counts[has])[:-1]])
            pen[has] = np.maximum(0.0, -np.minimum.reduceat(np.where(on_floor, dist, np.inf), starts))
            deep_self = ~on_floor & (dist < -self.contacts.self_depth_m)
            selfc[frame[deep_self]] = True
            off_foot = on_floor & ~self._foot_geom[robot_geom]
            other[frame[off_foot & (dist < self.config.floor_touch_m)]] = True
            near[frame[off_foot & (dist < self.config.near_floor_m)]] = True
            if contacts:
                keep = deep_self | (on_floor & (dist < 0.0))
                listed = Contacts(frame=frame[keep], pos_w=np.concatenate(points)[keep], depth_m=-dist[keep],
                                  bodies=self._spec_body[m.geom_bodyid[geom[keep]]], floor=on_floor[keep])
        if contacts and listed is None:
            listed = Contacts(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 2), np.int64),
                              np.zeros(0, bool))
        return RobotPass(pos[:, self._bodies], mat[:, self._bodies].reshape(T, -1, 3, 3), pen, selfc, other, near,
                         listed)

    def score_motion(self, motion, file: str = "") -> ClipScore:
        """Score a `RobotMotion`, or a human motion (duck-typed on `joint_pos_w`)."""
        if hasattr(motion, "joint_pos_w"):
            scores = self.human_scores(motion)
        else:
            scores = self.robot_scores(motion)
        decision, reasons, composite = decide(scores, self.config)
        return ClipScore(file=file, decision=decision, reasons=reasons, score=composite, scores=scores)

    def score_file(self, path: str | Path) -> ClipScore:
        """Load a HoloMotion NPZ (robot) or a HumanMotion NPZ (it has `joint_pos_w`) and score it. A clip with
        NaN or Inf in its motion is rejected (reason `finite`, naming the array and frame); a file that cannot
        be read raises `HoloError`."""
        from holodata.core.npzio import load_npz
        from holodata.formats.holonpz import motion_from_arrays

        path = Path(path)
        arrays = load_npz(path)
        for name, a in arrays.items():
            if a.dtype.kind == "f" and a.ndim > 0 and not np.isfinite(a).all():
                first = int(np.argwhere(~np.isfinite(a))[0][0])
                return ClipScore(file=str(path), decision="reject", score=0.0,
                                 reasons=(f"finite: '{name}' has NaN or Inf (first at frame {first})",),
                                 scores={"finite": 0.0, "frames": float(a.shape[0])})
        if "joint_pos_w" in arrays:
            from holodata.formats.human import load_human

            motion = load_human(path)
        else:
            motion = motion_from_arrays(path, arrays, self.spec).replace(bodies=None)
        return self.score_motion(motion, file=str(path))

    def robot_frames(self, motion: RobotMotion, contacts: bool = False) -> RobotFrames:
        """The per-frame findings behind a robot clip's scores (its qpos must be finite); `contacts`: with each
        floor and self contact listed (`RobotPass.contacts`)."""
        qpos = motion.qpos()
        qpos[:, 3:7] = rot.quat_normalize(qpos[:, 3:7])
        rp = self.robot_pass(qpos, contacts)
        sup = self.support(rp)
        if self.dynamics is None:
            return RobotFrames(rp, sup, None, None)
        c = self.config
        dyn = self.dynamics.analyse(motion, rp.body_pos, rp.body_rot, sup, c.smooth_sigma_s, c.friction,
                                    c.cop_margin_m, c.force_tol_frac)
        judged = np.ones_like(dyn.torque_ratio, dtype=bool)
        judged[:, self.groups["legs"]] = dyn.leg_torque_valid[:, None]
        return RobotFrames(rp, sup, dyn, judged)

    def score_frames(self, motion: RobotMotion, frames: RobotFrames, file: str = "") -> ClipScore:
        """The verdict on a robot clip from its `robot_frames` (the same as `score_motion`, without a second
        pass)."""
        scores = self._robot_scores(motion, frames)
        decision, reasons, composite = decide(scores, self.config)
        return ClipScore(file=file, decision=decision, reasons=reasons, score=composite, scores=scores)

    def robot_scores(self, motion: RobotMotion) -> dict[str, float]:
        """Every score of a robot clip (the dynamics ones NaN when `config.dynamics` is off)."""
        if not np.isfinite(motion.qpos()).all():
            return _non_finite(motion.num_frames, motion.fps)
        return self._robot_scores(motion, self.robot_frames(motion))

    def _robot_scores(self, motion: RobotMotion, frames: RobotFrames) -> dict[str, float]:
        c, s = self.config, self.spec
        rp, sup = frames.robot, frames.support
        # Skating: the foot's height is its lowest sole point, its horizontal motion the sole centre's. The
        # lowest point itself would jump between tied heel and toe spheres of a flat foot and read as sliding.
        foot = sup.sole_points_w.mean(axis=2)
        foot[..., 2] = sup.sole_height.min(axis=2)
        scores = kinematic_scores(motion.fps, motion.root_pos_w, motion.root_quat_w, rp.body_pos, foot,
                                  c.sole_contact_height_m, c)
        dt = 1.0 / motion.fps
        dof_vel = rot.central_diff(motion.dof_pos, dt)
        # Second differences, not a derivative of the smoothed central difference, so that a one-frame
        # outlier keeps its full height (2δ/dt² for a glitch δ).
        dof_acc = np.diff(motion.dof_pos, n=2, axis=0) / dt**2 if motion.num_frames > 2 else np.zeros((1, 29))
        excess = np.maximum(s.dof_lower - motion.dof_pos, motion.dof_pos - s.dof_upper)
        scores.update({
            "finite": 1.0,
            "joint_speed_max": float(np.abs(dof_vel).max()),
            "joint_speed_p99": float(np.percentile(np.abs(dof_vel).max(axis=1), 99)),
            "joint_acc_max": float(np.abs(dof_acc).max()),
            "joint_acc_p99": float(np.percentile(np.abs(dof_acc).max(axis=1), 99)),
            "joint_limit_frames": float((excess > c.limit_tol_rad).any(axis=1).sum()),
            "joint_limit_excess_max": float(max(0.0, excess.max())),
            "penetration_max_m": float(rp.penetration_m.max()),
            "penetration_frames": float((rp.penetration_m > c.penetration_max_m[0]).sum()),
            "self_collision_frames": float(rp.self_collision.sum()),
            "self_collision_ratio": float(rp.self_collision.mean()),
        })
        if frames.dynamics is not None:
            scores.update(self._dynamics_scores(motion, frames.dynamics, frames.torque_judged))
        else:
            scores.update(dict.fromkeys(DYNAMICS_SCORES, math.nan))
        return scores

    def support(self, rp: RobotPass) -> Support:
        """What touches the floor in each frame of a robot pass: sole spheres by height, other geoms from
        MuJoCo's floor contacts."""
        c = self.config
        R = rp.body_rot[:, self._foot_body, None]  # (T, F, 1, 3, 3)
        sole_w = rp.body_pos[:, self._foot_body, None] + (R @ self._sole_local[..., None])[..., 0]
        height = sole_w[..., 2] - self._sole_radius
        return Support(sole_points_w=sole_w, sole_height=height, sole_contact=height < c.sole_contact_height_m,
                       other_contact=rp.other_contact,
                       near_floor=rp.near_floor | (height.min(axis=(1, 2)) < c.near_floor_m))

    def _dynamics_scores(self, motion, dyn: DynamicsResult, judged: np.ndarray) -> dict[str, float]:
        dt = 1.0 / motion.fps
        out = {}
        ratio = np.where(judged, dyn.torque_ratio, 0.0)
        for group in JOINT_GROUPS:
            out[f"torque_exceed_{group}"] = float((ratio[:, self.groups[group]] > 1.0).any(axis=1).mean())
        out["torque_ratio_max"] = float(ratio.max())
        out["torque_ratio_p99"] = float(np.percentile(ratio.max(axis=1), 99))
        out["leg_torque_valid_ratio"] = float(dyn.leg_torque_valid.mean())
        for name in ("pulling", "flying", "slipping"):
            out[f"{name}_s"] = float(getattr(dyn, name).sum() * dt)
        out["cop_outside_ratio"] = float(dyn.cop_outside.mean())
        return out

    def human_scores(self, motion) -> dict[str, float]:
        """Kinematic scores of a human clip from its joint centres (robot-only scores are NaN)."""
        pos = np.asarray(motion.joint_pos_w, dtype=np.float64)
        quat = np.asarray(motion.joint_quat_w, dtype=np.float64)
        if not (np.isfinite(pos).all() and np.isfinite(quat).all()):
            return _non_finite(pos.shape[0], motion.fps)
        feet = _human_feet(motion)
        scores = kinematic_scores(motion.fps, pos[:, 0], quat[:, 0], pos, pos[:, feet], self.config.contact_height_m,
                                  self.config)
        scores["finite"] = 1.0
        return {**dict.fromkeys(ROBOT_ONLY_SCORES, math.nan), **scores}


DYNAMICS_SCORES = (
    *(f"torque_exceed_{g}" for g in JOINT_GROUPS), "torque_ratio_max", "torque_ratio_p99", "leg_torque_valid_ratio",
    "pulling_s", "flying_s", "slipping_s", "cop_outside_ratio",
)
ROBOT_ONLY_SCORES = (
    "joint_speed_max", "joint_speed_p99", "joint_acc_max", "joint_acc_p99", "joint_limit_frames",
    "joint_limit_excess_max", "penetration_max_m", "penetration_frames", "self_collision_frames",
    "self_collision_ratio", *DYNAMICS_SCORES,
)


def _human_feet(motion) -> np.ndarray:
    """Foot joints of a human skeleton: its own `foot_indices()` when it has one, else by name."""
    if hasattr(motion, "foot_indices"):
        idx = np.asarray(motion.foot_indices(), dtype=np.int64)
        if idx.size:
            return idx
    words = ("toe", "foot", "ankle")
    idx = [i for i, n in enumerate(motion.joint_names) if any(w in n.lower() for w in words)]
    if not idx:
        source = getattr(motion, "metadata", {}).get("source_file")
        raise HoloError(source, "no foot joints (toe/foot/ankle) to score skating")
    return np.array(idx, dtype=np.int64)


def _non_finite(frames: int, fps: float) -> dict[str, float]:
    return {"finite": 0.0, "frames": float(frames), "duration_s": frames / fps}
# The unit of each score, for plot axes; ratios are shares of the frames (or foot-frames) in [0, 1].
UNITS = {
    "score": "composite, 0 to 1",
    "finite": "1 = all values finite",
    "frames": "frames",
    "duration_s": "s",
    "root_speed_max": "m/s",
    "root_ang_speed_max": "rad/s",
    "root_z_drift_max": "m",
    "jerk_max": "m/s³",
    "jerk_p99": "m/s³",
    "body_jerk_max": "m/s³",
    "body_jerk_p99": "m/s³",
    "body_speed_max": "m/s",
    "body_below_floor_m": "m",
    "float_time_max_s": "s",
    "skate_ratio": "share of foot-frames",
    "joint_speed_max": "rad/s",
    "joint_speed_p99": "rad/s",
    "joint_acc_max": "rad/s²",
    "joint_acc_p99": "rad/s²",
    "joint_limit_frames": "frames",
    "joint_limit_excess_max": "rad",
    "penetration_max_m": "m",
    "penetration_frames": "frames",
    "self_collision_frames": "frames",
    "self_collision_ratio": "share of frames",
    **{f"torque_exceed_{g}": "share of frames" for g in JOINT_GROUPS},
    "torque_ratio_max": "torque / effort limit",
    "torque_ratio_p99": "torque / effort limit",
    "leg_torque_valid_ratio": "share of frames",
    "pulling_s": "s",
    "flying_s": "s",
    "slipping_s": "s",
    "cop_outside_ratio": "share of frames",
}
