"""The score's per-frame findings of a robot clip, for the viewer's markers and plots: one `Scorer` pass
(`Scorer.robot_frames`, with each contact listed) gives both them and the clip's verdict, so what the viewer
marks is what `holo score` counted."""

from __future__ import annotations

import numpy as np

from holodata.formats.motion import RobotMotion
from holodata.render.viewer.clip import Overlays
from holodata.score.scorer import ClipScore, RobotFrames, Scorer


def overlays(frames: RobotFrames, scorer: Scorer) -> Overlays:
    """The viewer's `Overlays` from a scoring pass."""
    rp, sup, c = frames.robot, frames.support, frames.robot.contacts
    ratio = None
    if frames.dynamics is not None:
        ratio = np.where(frames.torque_judged, frames.dynamics.torque_ratio, np.nan)
    return Overlays(sole_points_w=sup.sole_points_w, sole_contact=sup.sole_contact, penetration_m=rp.penetration_m,
                    self_collision=rp.self_collision, contact_frame=c.frame, contact_pos_w=c.pos_w,
                    contact_depth_m=c.depth_m, contact_bodies=c.bodies, contact_floor=c.floor, torque_ratio=ratio,
                    groups=scorer.groups, body_names=scorer.spec.body_names,
                    deep_m=scorer.config.penetration_max_m[0])


def scored(motion: RobotMotion, scorer: Scorer, file: str = "") -> tuple[ClipScore, Overlays]:
    """The clip's verdict and its per-frame findings, from one pass."""
    frames = scorer.robot_frames(motion, contacts=True)
    return scorer.score_frames(motion, frames, file), overlays(frames, scorer)


def verdict_lines(score: ClipScore, known: tuple[str, float | None] | None = None) -> tuple[str, ...]:
    """Markdown lines of a verdict: the decision and composite score, then each reason. `known`: the decision
    and score a catalog records for the clip; said as well when the score here differs (another score
    config, or a changed clip)."""
    head = f"score: **{score.decision}**, {score.score:.2f}"
    if known is not None:
        decision, value = known
        same = decision == score.decision and value is not None and abs(value - score.score) < 5e-3
        head += " (as in the catalog)" if same else (
            f"; the catalog says **{decision}**, {'–' if value is None else f'{value:.2f}'}")
    return (head, *(f"- {r}" for r in score.reasons))
