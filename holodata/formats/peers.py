"""Robot-motion formats of the peers → `RobotMotion`: Unitree CSV, mjlab/BeyondMimic NPZ, GMR pickle.

Each reader checks its input and raises a one-line `HoloError` naming the file and the problem.
"""

from __future__ import annotations

import pickle
import warnings
from pathlib import Path

import numpy as np

from holodata.core import rotations as rot
from holodata.core.errors import HoloError
from holodata.core.npzio import load_npz
from holodata.core.robot import G1_JOINT_NAMES, RobotSpec
from holodata.formats.holonpz import checked_unit_quat
from holodata.formats.motion import DEFAULT_FPS, RobotMotion

UNITREE_CSV_FPS = 30.0
UNITREE_CSV_COLUMNS = 36


def read_unitree_csv(path: Path, spec: RobotSpec) -> RobotMotion:
    """No header, 36 columns at 30 fps: root xyz (m), root quaternion x y z w, 29 joint angles (rad)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # an empty file is reported below, as an error
            data = np.loadtxt(path, delimiter=",", dtype=np.float64, ndmin=2)
    except ValueError as e:
        raise HoloError(path, f"not a numeric CSV: {e}") from None
    if data.shape[0] == 0:
        raise HoloError(path, "CSV has zero frames")
    if data.shape[1] != UNITREE_CSV_COLUMNS:
        raise HoloError(path, f"expected {UNITREE_CSV_COLUMNS} columns (root xyz, quat xyzw, 29 joints), "
                        f"found {data.shape[1]}")
    _check_finite(path, data, "CSV")
    quat = checked_unit_quat(path, rot.xyzw_to_wxyz(data[:, 3:7]), "root quaternion")
    return RobotMotion(UNITREE_CSV_FPS, data[:, 0:3], quat, data[:, 7:36])


def read_mjlab_npz(path: Path, spec: RobotSpec) -> RobotMotion:
    """mjlab/BeyondMimic motion NPZ: `fps`, `joint_pos` (T, J), `body_pos_w`/`body_quat_w` (wxyz), body 0 = root.

    Joints are mapped by `joint_names` when the file has them; a file for another robot is refused.
    """
    z = load_npz(path)
    for key in ("joint_pos", "body_pos_w", "body_quat_w"):
        if key not in z:
            raise HoloError(path, f"missing key '{key}'")
    fps = float(np.asarray(z.get("fps", DEFAULT_FPS)).reshape(-1)[0])
    if not np.isfinite(fps) or fps <= 0:
        raise HoloError(path, f"fps must be positive, got {fps}")
    joint_pos = np.asarray(z["joint_pos"], dtype=np.float64)
    if joint_pos.ndim != 2 or joint_pos.shape[0] == 0:
        raise HoloError(path, f"'joint_pos' must be (T, J) with T > 0, got {joint_pos.shape}")
    if "joint_names" in z:
        joint_pos = _map_joints(path, joint_pos, [str(n) for n in z["joint_names"]])
    elif joint_pos.shape[1] != spec.num_dofs:
        raise HoloError(path, f"motion has {joint_pos.shape[1]} joints: it is for another robot "
                        f"(holo targets the G1 with {spec.num_dofs} DoF)")
    T = joint_pos.shape[0]
    body_pos, body_quat = np.asarray(z["body_pos_w"], np.float64), np.asarray(z["body_quat_w"], np.float64)
    if body_pos.shape[:1] != (T,) or body_pos.ndim != 3 or body_quat.shape[:2] != body_pos.shape[:2]:
        raise HoloError(path, f"'body_pos_w' {body_pos.shape} / 'body_quat_w' {body_quat.shape} do not match "
                        f"{T} frames")
    for name, arr in (("joint_pos", joint_pos), ("body_pos_w", body_pos), ("body_quat_w", body_quat)):
        _check_finite(path, arr, name)
    quat = checked_unit_quat(path, body_quat[:, 0], "body_quat_w")
    return RobotMotion(fps, body_pos[:, 0].copy(), quat, joint_pos)


def read_gmr_pickle(path: Path, spec: RobotSpec, trust_pickle: bool = False) -> RobotMotion:
    """GMR's output pickle (`fps`, `root_pos`, `root_rot` x y z w, `dof_pos`). Loading a pickle runs code:
    only with `trust_pickle=True`, i.e. when the user says they trust the file."""
    if not trust_pickle:
        raise HoloError(path, "GMR files are pickles, which run code when loaded; pass --trust-pickle if you "
                        "trust this file")
    try:
        with open(path, "rb") as f:
            d = pickle.load(f)  # noqa: S301 - the user said they trust this file
    except Exception as e:
        raise HoloError(path, f"cannot unpickle: {e}") from None
    if not isinstance(d, dict):
        raise HoloError(path, "pickle does not hold a dict")
    for key in ("fps", "root_pos", "root_rot", "dof_pos"):
        if key not in d:
            raise HoloError(path, f"missing key '{key}'")
    fps = float(d["fps"])
    dof = np.asarray(d["dof_pos"], np.float64)
    root_pos = np.asarray(d["root_pos"], np.float64)
    root_rot = np.asarray(d["root_rot"], np.float64)
    if fps <= 0:
        raise HoloError(path, f"fps must be positive, got {fps}")
    if dof.ndim != 2 or dof.shape[1] != spec.num_dofs or dof.shape[0] == 0:
        raise HoloError(path, f"'dof_pos' must be (T, {spec.num_dofs}) with T > 0, got {dof.shape}")
    if root_pos.shape != (dof.shape[0], 3) or root_rot.shape != (dof.shape[0], 4):
        raise HoloError(path, "root_pos/root_rot do not match dof_pos in length or width")
    for name, arr in (("dof_pos", dof), ("root_pos", root_pos), ("root_rot", root_rot)):
        _check_finite(path, arr, name)
    quat = checked_unit_quat(path, rot.xyzw_to_wxyz(root_rot), "root_rot")
    return RobotMotion(fps, root_pos, quat, dof)


def _map_joints(path: Path, joint_pos: np.ndarray, names: list[str]) -> np.ndarray:
    canon = {n.removesuffix("_joint"): i for i, n in enumerate(names)}
    if len(names) != joint_pos.shape[1]:
        raise HoloError(path, f"joint_names lists {len(names)} joints but joint_pos has {joint_pos.shape[1]}")
    missing = [n for n in G1_JOINT_NAMES if n.removesuffix("_joint") not in canon]
    if missing:
        raise HoloError(path, f"motion has {len(names)} joints and lacks {len(missing)} of the G1's 29 "
                        f"(e.g. {missing[0]}): it is for another robot")
    return joint_pos[:, [canon[n.removesuffix("_joint")] for n in G1_JOINT_NAMES]]


def _check_finite(path: Path, arr: np.ndarray, name: str) -> None:
    if not np.isfinite(arr).all():
        row = int(np.argwhere(~np.isfinite(arr))[0][0])
        raise HoloError(path, f"{name} has NaN or Inf (first at frame {row})")
