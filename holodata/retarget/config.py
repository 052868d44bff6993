"""Mapping configurations: which robot body follows which human joint, how, and the solver's and
foot contacts' settings.

The packaged ones are data, one per source skeleton (`holodata/retarget/configs/retarget_<skeleton>.toml`),
loaded and checked by `load_config`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

from holodata.core.config import check_keys, dataclass_from_dict, read_toml
from holodata.core.errors import HoloError
from holodata.core.robot import RobotSpec
from holodata.formats.human import HumanMotion

CONFIG_DIR = Path(__file__).parent / "configs"
# The tables of a mapping file: [[body]] entries, [ik], [contact] and [collision] (groups and their pairs).
_FILE_KEYS = ("skeleton", "body", "ik", "contact", "collision")
ANCHOR_KINDS = ("root", "rigid", "bone")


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


def load_config(path: str | Path) -> RetargetConfig:
    """Read and check a TOML mapping configuration (structure only; `check_config` checks names)."""
    path = Path(path)
    raw = read_toml(path)
    raw_bytes = path.read_bytes()
    check_keys(raw, _FILE_KEYS, path)
    try:
        bodies = [dataclass_from_dict(BodyMap, b, path=path, where=f"body[{i}]")
                  for i, b in enumerate(raw.get("body", []))]
        ik = dataclass_from_dict(IKSettings, raw.get("ik", {}), path=path, where="ik")
        c = dict(raw["contact"])
        # The file names each side's joints and foot; the settings hold them as (left, right) pairs.
        sides = {"joints": (c.pop("joints_left"), c.pop("joints_right")), "robot": (c.pop("robot_left"),
                                                                                   c.pop("robot_right"))}
        check_keys(c, [k for k in ContactSettings.__dataclass_fields__ if k not in sides], path, "contact")
        contact = dataclass_from_dict(ContactSettings, {**c, **sides}, path=path, where="contact")
        col = dict(raw.get("collision", {}))  # group name → its bodies, and `pairs` of group names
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
        if b.anchor not in ANCHOR_KINDS:
            raise HoloError(path, f"body {b.robot!r}: anchor must be one of {', '.join(ANCHOR_KINDS)}, "
                                  f"got {b.anchor!r}")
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
