"""AMASS (SMPL / SMPL-H / SMPL-X parameters) → `HumanMotion` of the 22 SMPL body joints.

Frames: SMPL's model frame is Y-up, facing +Z, left +X. AMASS `root_orient` (the first 3 pose values) already
maps that body into AMASS's Z-up world and `trans` is in that world (m); the posed pelvis is `trans + J₀`,
with J₀ the unrotated rest pelvis position, because SMPL rotates the body about its own pelvis joint.

Two ways to get the rest joints J (22, 3):

- exact: J = J_regressor · (v_template + shapedirs · betas) from the licensed body-model files of the clip's
  model type and gender (`find_body_model`, `load_body_model`).
- template: the public zero-shape neutral skeleton (parent-relative offsets as published in PHC's
  `smpl_humanoid.xml`), scaled to the height GMR estimates from betas, 1.66 + 0.1·betas[0] m.
"""

from __future__ import annotations

import functools
import math
import os
import pickle
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from holodata.core.errors import HoloError
from holodata.core.files import sha256_file
from holodata.core.rotations import matrix_to_quat, quat_conj, quat_from_rotvec, quat_right_matrix
from holodata.formats.human import HumanMotion, forward_kinematics

SMPL_JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
    "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)
SMPL_PARENTS = np.array([-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19],
                        dtype=np.int64)
NUM_BODY_JOINTS = len(SMPL_JOINT_NAMES)

# Zero-shape neutral SMPL rest skeleton, model frame (Y-up, m): row 0 is the pelvis position, the others are
# offsets from the parent joint. Numbers as published in PHC's phc/data/assets/mjcf/smpl_humanoid.xml.
TEMPLATE_OFFSETS = np.array([
    [-0.0018, -0.2233, 0.0282], [0.0695, -0.0914, -0.0068], [-0.0677, -0.0905, -0.0043],
    [-0.0025, 0.1090, -0.0267], [0.0343, -0.3752, -0.0045], [-0.0383, -0.3826, -0.0089],
    [0.0055, 0.1352, 0.0011], [-0.0136, -0.3980, -0.0437], [0.0158, -0.3984, -0.0423],
    [0.0015, 0.0529, 0.0254], [0.0264, -0.0558, 0.1193], [-0.0254, -0.0481, 0.1233],
    [-0.0028, 0.2139, -0.0429], [0.0788, 0.1217, -0.0341], [-0.0818, 0.1188, -0.0386],
    [0.0052, 0.0650, 0.0513], [0.0910, 0.0305, -0.0089], [-0.0960, 0.0326, -0.0091],
    [0.2596, -0.0128, -0.0275], [-0.2537, -0.0133, -0.0214], [0.2492, 0.0090, -0.0012],
    [-0.2553, 0.0078, -0.0056],
])
# GMR's height estimate; at betas = 0 it gives the zero-shape body's 1.66 m, so that is the template's height.
TEMPLATE_HEIGHT_M = 1.66
HEIGHT_PER_BETA0_M = 0.1
# Video-reconstructed betas can be wild; a stature outside this range is clamped rather than believed.
HEIGHT_RANGE_M = (1.2, 2.2)

# Rows are the model's forward (+Z), left (+X) and up (+Y) axes: maps the model frame onto X-forward Z-up,
# so that a joint quaternion of identity means "rest pose, upright, facing +X".
_MODEL_TO_REST = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
_REST_QUAT = matrix_to_quat(_MODEL_TO_REST)

# Frames per FK call: long clips in pieces that stay in cache run about 4x faster than in one piece.
_FK_CHUNK = 4096
_POSE_WIDTHS = {72: "smpl", 156: "smplh", 165: "smplx"}
_BODY_MODEL_FILES = ("J_regressor", "v_template", "shapedirs", "kintree_table")

TEMPLATE_WARNING = ("no --body-model given: using the zero-shape SMPL template skeleton scaled to the height "
                    "estimated from betas (body_model 'template'); pass --body-model DIR for exact joints")


@dataclass(frozen=True)
class AmassClip:
    """Parameters of one AMASS clip. body_pose: (T, 22, 3) axis-angle rad (root first); trans: (T, 3) m."""

    body_pose: np.ndarray
    trans: np.ndarray
    betas: np.ndarray
    gender: str
    fps: float
    fps_source: str
    model_type: str


def _read_key(z, path, key: str) -> np.ndarray:
    try:
        return z[key]
    except ValueError as e:
        if "pickle" in str(e).lower():
            raise HoloError(path, f"'{key}' holds pickled objects; refusing to unpickle") from None
        raise HoloError(path, f"'{key}' is unreadable ({e})") from None
    except (zipfile.BadZipFile, EOFError, OSError, KeyError) as e:
        raise HoloError(path, f"'{key}' is unreadable (truncated file? {e})") from None


def _as_text(arr: np.ndarray) -> str:
    value = arr.item() if arr.ndim == 0 else arr.reshape(-1)[0]
    if isinstance(value, bytes):
        value = value.decode("utf-8", "replace")
    return str(value).strip().lower()


def _float_array(path, key: str, arr: np.ndarray, ndim: int) -> np.ndarray:
    if arr.dtype.kind not in "fiu" or arr.ndim != ndim:
        raise HoloError(path, f"'{key}' must be a {ndim}-D numeric array, got {arr.dtype} {arr.shape}")
    arr = arr.astype(np.float64)
    bad = ~np.isfinite(arr)
    if bad.any():
        where = f" (first at frame {np.argwhere(bad)[0][0]})" if ndim > 1 else ""
        raise HoloError(path, f"'{key}' has NaN or inf{where}")
    return arr


def read_amass(path: str | os.PathLike, source_fps: float | None = None) -> AmassClip:
    """Read any AMASS variant with `allow_pickle=False`, touching only the keys it needs.

    `source_fps` overrides (or supplies) the file's frame rate.
    """
    path = Path(path)
    if not path.is_file():
        raise HoloError(path, "file not found")
    if not zipfile.is_zipfile(path):
        raise HoloError(path, "not an NPZ archive (truncated or not a zip file)")
    try:
        z = np.load(path, allow_pickle=False)
    except (ValueError, zipfile.BadZipFile, EOFError, OSError) as e:
        raise HoloError(path, f"unreadable NPZ ({e})") from None
    with z:
        keys = set(z.files)
        if "trans" not in keys:
            raise HoloError(path, "missing 'trans' (not an AMASS file?)")
        trans = _float_array(path, "trans", _read_key(z, path, "trans"), 2)
        pose, model_type = _read_pose(z, path, keys)
        if len(pose) != len(trans):
            raise HoloError(path, f"poses have {len(pose)} frames but 'trans' has {len(trans)}")
        if trans.shape[1] != 3:
            raise HoloError(path, f"'trans' must be (T, 3), got {trans.shape}")
        if len(pose) == 0:
            raise HoloError(path, "zero frames")
        betas, gender = _read_body(z, path, keys)
        fps, fps_source = _read_fps(z, path, keys, source_fps)
    return AmassClip(pose.reshape(-1, NUM_BODY_JOINTS, 3), trans, betas, gender, fps, fps_source, model_type)


def _read_pose(z, path: Path, keys: set[str]) -> tuple[np.ndarray, str]:
    """The body pose (T, 66), root first, and the model type ('smpl', 'smplh' or 'smplx')."""
    # Stage-II SMPL-X files carry the body split out; prefer it, it is what the fit produced.
    if {"root_orient", "pose_body"} <= keys:
        root = _float_array(path, "root_orient", _read_key(z, path, "root_orient"), 2)
        body = _float_array(path, "pose_body", _read_key(z, path, "pose_body"), 2)
        if root.shape[1] != 3 or body.shape[1] != 63:
            raise HoloError(path, f"'root_orient' {root.shape} / 'pose_body' {body.shape} "
                                  "must be (T, 3) / (T, 63)")
        if len(root) != len(body):
            raise HoloError(path, f"'root_orient' has {len(root)} frames but 'pose_body' {len(body)}")
        pose = np.concatenate([root, body], axis=1)
        model_type = "smplx" if "pose_jaw" in keys else "smplh"
    elif "poses" in keys:
        poses = _float_array(path, "poses", _read_key(z, path, "poses"), 2)
        width = poses.shape[1]
        if width not in _POSE_WIDTHS:
            raise HoloError(path, f"unknown pose width {width} "
                                  "(expected 72 SMPL, 156 SMPL-H or 165 SMPL-X)")
        model_type = _POSE_WIDTHS[width]
        pose = poses[:, : 3 * NUM_BODY_JOINTS]
    else:
        raise HoloError(path, "missing 'poses' (or 'root_orient' + 'pose_body')")
    if "surface_model_type" in keys:
        declared = _as_text(_read_key(z, path, "surface_model_type"))
        if declared in ("smpl", "smplh", "smplx"):
            model_type = declared
    return pose, model_type


def _read_body(z, path: Path, keys: set[str]) -> tuple[np.ndarray, str]:
    """The shape `betas` (zeros when absent) and the gender ('neutral' when absent)."""
    if "betas" in keys:
        raw = _read_key(z, path, "betas")
        betas = _float_array(path, "betas", raw, raw.ndim)
        # Some exporters store (1, B) or per-frame (T, B) betas; a body has one shape, use the first row.
        betas = betas.reshape(-1) if betas.ndim <= 1 else betas.reshape(-1, betas.shape[-1])[0]
    else:
        betas = np.zeros(10)
    gender = _as_text(_read_key(z, path, "gender")) if "gender" in keys else "neutral"
    if gender not in ("male", "female", "neutral"):
        raise HoloError(path, f"unknown gender {gender!r} (expected male, female or neutral)")
    return betas, gender


def _read_fps(z, path: Path, keys: set[str], source_fps: float | None) -> tuple[float, str]:
    """The frame rate and where it came from: `source_fps` ('user'), else the file's own rate key."""
    if source_fps is not None:
        fps, fps_source = float(source_fps), "user"
    else:
        rate_key = next((k for k in ("mocap_framerate", "mocap_frame_rate") if k in keys), None)
        if rate_key is None:
            raise HoloError(path, "no frame rate ('mocap_framerate' or 'mocap_frame_rate'); "
                                  "pass the source fps")
        rate = _read_key(z, path, rate_key)
        if rate.dtype.kind not in "fiu" or rate.size != 1:
            raise HoloError(path, f"'{rate_key}' must be one number, got {rate.dtype} {rate.shape}")
        fps, fps_source = float(rate.reshape(-1)[0]), rate_key
    if not (math.isfinite(fps) and fps > 0):
        raise HoloError(path, f"frame rate must be > 0, got {fps:g}")
    return fps, fps_source


# --- rest skeletons ---------------------------------------------------------------------------------------


def template_height(betas: np.ndarray) -> float:
    """Standing height (m) estimated from betas as GMR does, clamped to `HEIGHT_RANGE_M`."""
    b0 = float(betas[0]) if len(betas) else 0.0
    return float(np.clip(TEMPLATE_HEIGHT_M + HEIGHT_PER_BETA0_M * b0, *HEIGHT_RANGE_M))


def template_rest_joints(height_m: float) -> np.ndarray:
    """(22, 3) rest joint positions in the model frame (Y-up, m) of the template scaled to `height_m`."""
    joints = np.zeros_like(TEMPLATE_OFFSETS)
    joints[0] = TEMPLATE_OFFSETS[0]
    for j in range(1, NUM_BODY_JOINTS):
        joints[j] = joints[SMPL_PARENTS[j]] + TEMPLATE_OFFSETS[j]
    return joints * (height_m / TEMPLATE_HEIGHT_M)


@dataclass(frozen=True)
class BodyModel:
    """The parts of a SMPL-family model file that joints depend on.

    j_regressor: (J, V); v_template: (V, 3) m, model frame; shapedirs: (V, 3, B); parents: (J,).
    """

    path: Path
    j_regressor: np.ndarray
    v_template: np.ndarray
    shapedirs: np.ndarray
    parents: np.ndarray

    def shaped_vertices(self, betas: np.ndarray) -> np.ndarray:
        n = min(len(betas), self.shapedirs.shape[2])
        return self.v_template + self.shapedirs[:, :, :n] @ betas[:n]

    def rest_joints(self, betas: np.ndarray) -> np.ndarray:
        """(22, 3) body joints of the shaped rest mesh, model frame, m."""
        return (self.j_regressor[:NUM_BODY_JOINTS] @ self.shaped_vertices(betas)).astype(np.float64)

    def height(self, betas: np.ndarray) -> float:
        """Stature of the shaped rest mesh: its extent along the model's up axis (Y), m."""
        y = self.shaped_vertices(betas)[:, 1]
        return float(y.max() - y.min())


def _dense(x) -> np.ndarray:
    # Official .pkl models keep J_regressor as a scipy sparse matrix and arrays as chumpy objects.
    if hasattr(x, "toarray"):
        x = x.toarray()
    elif hasattr(x, "r"):
        x = x.r
    return np.asarray(x, dtype=np.float64)


def load_body_model(path: str | os.PathLike, trust_pickle: bool = False) -> BodyModel:
    """Load a SMPL / SMPL-H / SMPL-X model file (.npz; .pkl only with `trust_pickle`, as pickle runs code)."""
    path = Path(path)
    if path.suffix == ".pkl":
        if not trust_pickle:
            raise HoloError(path, "is a pickle, which runs code when loaded; convert it to .npz or pass the "
                                  "trust flag (--trust-pickle) if you trust this file")
        try:
            with open(path, "rb") as f:
                raw = pickle.load(f, encoding="latin1")
        except Exception as e:  # noqa: BLE001 - unpickling can raise anything; report it as bad input
            raise HoloError(path, f"cannot unpickle body model ({type(e).__name__}: {e})") from None
        if not isinstance(raw, dict):
            raise HoloError(path, f"body model pickle holds a {type(raw).__name__}, not a dict")
        parts = {k: raw[k] for k in _BODY_MODEL_FILES if k in raw}
    else:
        if not zipfile.is_zipfile(path):
            raise HoloError(path, "body model is not an NPZ archive (truncated or not a zip file)")
        with np.load(path, allow_pickle=False) as z:
            parts = {k: _read_key(z, path, k) for k in _BODY_MODEL_FILES if k in z.files}
    missing = [k for k in _BODY_MODEL_FILES if k not in parts]
    if missing:
        raise HoloError(path, f"body model lacks '{missing[0]}'")
    jreg, vt, sd, kt = (_dense(parts[k]) for k in _BODY_MODEL_FILES)
    V = vt.shape[0]
    if vt.shape != (V, 3) or sd.ndim != 3 or sd.shape[:2] != (V, 3) or jreg.ndim != 2 or jreg.shape[1] != V:
        raise HoloError(path, f"body model shapes disagree: v_template {vt.shape}, shapedirs {sd.shape}, "
                              f"J_regressor {jreg.shape}")
    parents = kt[0].astype(np.int64)
    # Model files write the root's parent as uint32 max (4294967295) or -1.
    parents[0] = -1
    if jreg.shape[0] < NUM_BODY_JOINTS or not np.array_equal(parents[:NUM_BODY_JOINTS], SMPL_PARENTS):
        raise HoloError(path, "kinematic tree is not SMPL's (first 22 joints)")
    return BodyModel(path, jreg, vt, sd, parents)


# A batch imports many clips with the same few models; SMPL-X files are large, so load each once.
_cached_body_model = functools.lru_cache(maxsize=8)(load_body_model)


def find_body_model(model_dir: str | os.PathLike, model_type: str, gender: str,
                    trust_pickle: bool = False) -> Path:
    """The model file under `model_dir` for `model_type` (smpl|smplh|smplx) and `gender`.

    Accepts the usual layouts (`smplx/SMPLX_FEMALE.npz`, `smplh/female/model.npz`, `SMPL_NEUTRAL.npz`,
    SMPL's own `basicmodel_f_lbs_*.pkl`): a file matches when its path names the model type and the
    gender. Falls back to the neutral model.
    """
    root = Path(model_dir)
    if not root.is_dir():
        raise HoloError(root, "body-model folder not found")
    suffixes = (".npz", ".pkl") if trust_pickle else (".npz",)
    files = sorted(f for f in root.rglob("*") if f.is_file() and f.suffix in suffixes)

    def kind(f: Path) -> str | None:
        s = str(f.relative_to(root)).lower()
        return next((t for t in ("smplx", "smplh", "smpl") if t in s),
                    "smpl" if "basicmodel" in f.name.lower() else None)

    def sex(f: Path) -> str | None:
        s = str(f.relative_to(root)).lower()
        short = {"basicmodel_f_": "female", "basicmodel_m_": "male"}
        return next((g for g in ("female", "neutral", "male") if g in s),
                    next((g for k, g in short.items() if k in f.name.lower()), None))

    for g in (gender, "neutral"):
        hits = [f for f in files if kind(f) == model_type and sex(f) == g]
        if hits:
            return hits[0]
    raise HoloError(root, f"no {model_type} body model for gender {gender!r} (or neutral) in this folder")


# --- forward kinematics -----------------------------------------------------------------------------------


def smpl_fk(body_pose: np.ndarray, trans: np.ndarray, rest_joints: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """World joint positions (T, 22, 3) m and orientations (T, 22, 4) wxyz (rest-relative, Z-up).

    body_pose: (T, 22, 3) axis-angle, root orientation first (model → world); trans: (T, 3) world m;
    rest_joints: (22, 3) model frame m.
    """
    offsets = rest_joints - rest_joints[np.maximum(SMPL_PARENTS, 0)]
    # Right-multiplying by the rest frame's inverse turns "model → world" into "rest pose → world".
    to_rest = quat_right_matrix(quat_conj(_REST_QUAT))
    T = len(trans)
    pos, quat = np.empty((T, NUM_BODY_JOINTS, 3)), np.empty((T, NUM_BODY_JOINTS, 4))
    for i in range(0, T, _FK_CHUNK):
        s = slice(i, i + _FK_CHUNK)
        pos[s], quat[s] = forward_kinematics(SMPL_PARENTS, offsets, trans[s] + rest_joints[0],
                                             quat_from_rotvec(body_pose[s]), quat_map=to_rest)
    return pos, quat


def load_amass(path: str | os.PathLike, body_model: str | os.PathLike | None = None,
               trust_pickle: bool = False, source_fps: float | None = None) -> HumanMotion:
    """Import one AMASS clip; `body_model` is a folder of licensed model files (None: the template)."""
    clip = read_amass(path, source_fps)
    if body_model is not None:
        model_path = find_body_model(body_model, clip.model_type, clip.gender, trust_pickle)
        model = _cached_body_model(model_path, trust_pickle)
        rest = model.rest_joints(clip.betas)
        height = model.height(clip.betas)
        model_meta = {"body_model": "exact", "body_model_file": model_path.name}
    else:
        # Python's default filter shows this once per process; the CLI shows it once per run.
        warnings.warn(TEMPLATE_WARNING, UserWarning, stacklevel=2)
        height = template_height(clip.betas)
        rest = template_rest_joints(height)
        model_meta = {"body_model": "template", "height_source": "1.66 + 0.1*betas[0] (GMR)"}
    pos, quat = smpl_fk(clip.body_pose, clip.trans, rest)
    meta = {
        "source_format": "amass",
        "source_file": str(path),
        "source_sha256": sha256_file(path),
        "source_frames": int(len(clip.trans)),
        "skeleton": "smpl",
        "model_type": clip.model_type,
        "height_m": height,
        "gender": clip.gender,
        "betas": clip.betas.tolist(),
        "fps": clip.fps,
        "fps_source": clip.fps_source,
        **model_meta,
    }
    return HumanMotion(clip.fps, SMPL_JOINT_NAMES, SMPL_PARENTS.copy(), pos, quat, meta)
