"""A human clip as the viewer draws it: at the robot's frame rate, frame by frame as it was retargeted, with
the targets the retargeting IK tracked (`holodata.retarget.clip.track_targets`, the same function `retarget`
calls, so a target drawn is a target the solver followed)."""

from __future__ import annotations

from pathlib import Path

from holodata.core.errors import HoloError, error_line
from holodata.core.robot import RobotSpec, build_kinematic_model
from holodata.formats.human import HumanMotion
from holodata.formats.motion import DEFAULT_FPS
from holodata.render.viewer.clip import Skeleton, TargetLinks
from holodata.retarget.clip import track_targets
from holodata.retarget.config import check_config, config_path_for, load_config
from holodata.retarget.rest import RobotRest, robot_rest

_RESTS: dict[str, RobotRest] = {}


def _rest(spec: RobotSpec) -> RobotRest:
    """The robot's rest geometry, computed once per MJCF."""
    key = str(spec.xml_path)
    if key not in _RESTS:
        _RESTS[key] = robot_rest(build_kinematic_model(spec, floor=True), spec)
    return _RESTS[key]


def human_layers(human: HumanMotion, spec: RobotSpec, robot_meta: dict | None = None, fps: float = DEFAULT_FPS) \
        -> tuple[Skeleton, TargetLinks | None, tuple[str, ...]]:
    """(skeleton, targets, notes) of `human` at `fps`, as the packaged retarget config of its skeleton makes
    them. `robot_meta`: the metadata of the clip retargeted from it; a note says when that clip was made with
    another config (its targets may then differ from the ones drawn). Without a config for the skeleton, the
    skeleton alone, at its own rate, and a note why."""
    try:
        config = load_config(config_path_for(human.skeleton))
        check_config(config, spec, human)
        tracked = track_targets(human, config, _rest(spec), fps)
    except HoloError as e:
        skeleton = Skeleton(human.joint_pos_w, human.parents, human.joint_names, human.fps)
        return skeleton, None, (f"no retarget targets: {error_line(e)}",)
    h = tracked.human
    notes = []
    if tracked.dropped:
        notes.append(f"{tracked.dropped} leading reference frame(s) of the human clip dropped, as retargeting does")
    used = (robot_meta or {}).get("config_sha256")
    if used and used != config.sha256:
        notes.append(f"targets from the packaged {Path(config.path).name}; the robot clip was retargeted with another "
                     f"config (sha256 {used[:12]}…)")
    targets = TargetLinks(tracked.planted.pos, spec.body_indices(tracked.planted.bodies), tracked.planted.bodies)
    return Skeleton(h.joint_pos_w, h.parents, h.joint_names, h.fps), targets, tuple(notes)
