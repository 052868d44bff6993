"""The human in the viewer: its skeleton as bones and joints, beside the robot or over it, and the retarget
targets with a line from each to the robot body it pulls (the line's length is the retarget error there).

Retargeting scales the human's root trajectory to the robot's size, so the two drift apart in the world; the
skeleton is drawn moved in the floor plane so that its root stands on the robot's pelvis (over it) or about 1 m
beside it, in every frame. The targets are drawn where they are: in the robot's world.
"""

from __future__ import annotations

import numpy as np

from holodata.render.viewer.clip import Skeleton, TargetLinks

BONE_COLOR = (225, 110, 20)
JOINT_COLOR = (180, 70, 0)
TARGET_COLOR = (200, 30, 160)
# The skeleton drawn beside the robot: 1.06 m to the screen's left from the default camera (its right and a
# little behind), as far from the camera as the robot, so that the two are drawn at one scale.
BESIDE_M = np.array([-0.75, -0.75, 0.0])
BONE_THICKNESS_M = 0.03
JOINT_SIZE_M = 0.04
_EMPTY = np.zeros((0, 2, 3))


class HumanLayer:
    """Scene nodes of the human skeleton and the retarget targets (hidden while a clip has none)."""

    def __init__(self, server):
        self.bones = server.scene.add_line_segments("/human/bones", _EMPTY, BONE_COLOR, thickness=BONE_THICKNESS_M)
        self.joints = server.scene.add_point_cloud("/human/joints", np.zeros((0, 3)), JOINT_COLOR,
                                                   point_size=JOINT_SIZE_M, point_shape="circle")
        self.targets = server.scene.add_point_cloud("/human/targets", np.zeros((0, 3)), TARGET_COLOR,
                                                    point_size=0.035, point_shape="diamond")
        self.links = server.scene.add_line_segments("/human/links", _EMPTY, TARGET_COLOR, thickness=0.006)
        self.skeleton: Skeleton | None = None
        self.target_links: TargetLinks | None = None
        self._child = np.zeros(0, dtype=np.int64)

    def load(self, skeleton: Skeleton | None, targets: TargetLinks | None) -> None:
        self.skeleton, self.target_links = skeleton, targets
        self._child = np.zeros(0, dtype=np.int64) if skeleton is None else np.flatnonzero(skeleton.parents >= 0)

    def draw(self, t: int, body_pos: np.ndarray | None, show_skeleton: bool, beside: bool,
             show_targets: bool) -> None:
        """Frame t (clamped to the human clip); body_pos (B, 3) m: the robot's bodies at t (pelvis first), None
        without a robot (the skeleton then stands where it is, and the targets get no links)."""
        sk = self.skeleton
        on = sk is not None and show_skeleton
        if on:
            p = sk.joint_pos_w[min(t, len(sk.joint_pos_w) - 1)].copy()
            if body_pos is not None:
                p[:, :2] += body_pos[0, :2] - p[0, :2] + (BESIDE_M[:2] if beside else 0.0)
            self.bones.points = np.stack([p[sk.parents[self._child]], p[self._child]], axis=1)
            self.bones.colors = np.broadcast_to(np.array(BONE_COLOR, np.uint8), (len(self._child), 2, 3))
            self.joints.points = p.astype(np.float32)
            self.joints.colors = np.broadcast_to(np.array(JOINT_COLOR, np.uint8), p.shape)
        self.bones.visible = self.joints.visible = on
        tl = self.target_links
        on = tl is not None and show_targets
        if on:
            q = tl.pos_w[min(t, len(tl.pos_w) - 1)]
            self.targets.points = q.astype(np.float32)
            self.targets.colors = np.broadcast_to(np.array(TARGET_COLOR, np.uint8), q.shape)
            if body_pos is not None:
                self.links.points = np.stack([q, body_pos[tl.bodies]], axis=1)
                self.links.colors = np.broadcast_to(np.array(TARGET_COLOR, np.uint8), (len(q), 2, 3))
        self.targets.visible = on
        self.links.visible = on and body_pos is not None
