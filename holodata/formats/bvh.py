"""BVH → `HumanMotion`: a parser for any hierarchy, forward kinematics and the Y-up → Z-up conversion.

Conventions: rotation channels are intrinsic and applied in the order listed (Zrotation Yrotation
Xrotation → R = Rz·Ry·Rx), in degrees. Position channels replace the matching OFFSET component (exporters
write absolute local translations there). End Sites only contribute to the skeleton's extent (height).

World frame: the skeleton's rest pose defines up (root → head), left (right → left limbs) and forward
(left × up); one rotation maps those onto Z-up, Y-left, X-forward, so identity joint quaternions mean
"rest pose, upright, facing +X". Lengths are scaled to metres by a unit detected from the skeleton
(a profile's unit if it gives a human height, else whichever common unit does) unless given.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from holodata.core.errors import HoloError
from holodata.core.files import sha256_file
from holodata.core.rotations import matrix_to_quat, quat_conj, quat_left_matrix, quat_right_matrix
from holodata.formats.human import (
    CMU_UNIT_M,
    HumanMotion,
    detect_skeleton,
    forward_kinematics,
)

_CHANNELS = {f"{a}{k}": (a.lower(), k) for a in "XYZ" for k in ("position", "rotation")}
# Units a BVH file is commonly written in, metres per unit.
UNIT_CANDIDATES_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu_asf": CMU_UNIT_M}
_TYPICAL_HEIGHT_M = 1.7
_PLAUSIBLE_HEIGHT_M = (1.0, 2.5)
_COMMENT = re.compile(r"(#|//).*")


@dataclass(frozen=True)
class BvhJoint:
    name: str
    parent: int
    offset: tuple[float, float, float]
    channels: tuple[str, ...]
    line: int


@dataclass(frozen=True)
class BvhFile:
    """A parsed BVH file in its own units and axes. motion: (T, C) channel values, C = Σ channels."""

    joints: tuple[BvhJoint, ...]
    end_sites: tuple[tuple[int, tuple[float, float, float]], ...]
    frame_time: float
    motion: np.ndarray

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def parents(self) -> np.ndarray:
        return np.array([j.parent for j in self.joints], dtype=np.int64)


def _tokens(lines: list[str], stop: int) -> list[tuple[str, int]]:
    out = []
    for i in range(stop):
        line = _COMMENT.sub("", lines[i]).replace("{", " { ").replace("}", " } ")
        out.extend((tok, i + 1) for tok in line.split())
    return out


def parse_bvh(text: str, path=None) -> BvhFile:
    """Parse BVH text; a malformed file raises `HoloError` with the line number."""
    lines = text.splitlines()
    motion_at = next((i for i, line in enumerate(lines)
                      if _COMMENT.sub("", line).strip().upper() == "MOTION"), None)
    if motion_at is None:
        raise HoloError(path, f"line {len(lines)}: missing MOTION section")
    joints, end_sites = _parse_hierarchy(_Tokens(_tokens(lines, motion_at), motion_at + 1, path))
    frames, frame_time, data_at = _motion_header(lines, motion_at, path)
    motion = _motion_data(lines, data_at, sum(len(j.channels) for j in joints), frames, path)
    return BvhFile(tuple(joints), tuple(end_sites), frame_time, motion)


class _Tokens:
    """The HIERARCHY section's tokens, taken in order; running out is an error at line `end_line` (MOTION)."""

    def __init__(self, toks: list[tuple[str, int]], end_line: int, path):
        self.toks, self.end_line, self.path, self.pos = toks, end_line, path, 0

    def take(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.toks):
            raise HoloError(self.path, f"line {self.end_line}: hierarchy ends early, expected {what}")
        self.pos += 1
        return self.toks[self.pos - 1]

    def number(self, what: str) -> float:
        tok, ln = self.take(what)
        try:
            value = float(tok)
        except ValueError:
            raise HoloError(self.path, f"line {ln}: expected {what}, got {tok!r}") from None
        if not math.isfinite(value):
            raise HoloError(self.path, f"line {ln}: {what} is not finite")
        return value

    def expect(self, word: str) -> None:
        tok, ln = self.take(word)
        if tok.upper() != word:
            raise HoloError(self.path, f"line {ln}: expected {word}, got {tok!r}")

    def channels(self) -> tuple[str, ...]:
        """`N name1 .. nameN` after a CHANNELS keyword."""
        n_tok, n_ln = self.take("channel count")
        if not n_tok.isdigit():
            raise HoloError(self.path, f"line {n_ln}: expected a channel count, got {n_tok!r}")
        chans = []
        for _ in range(int(n_tok)):
            c, c_ln = self.take("channel name")
            key = c[0].upper() + c[1:].lower()
            if key not in _CHANNELS:
                raise HoloError(self.path, f"line {c_ln}: unknown channel {c!r} (CHANNELS {n_tok} on line {n_ln})")
            chans.append(key)
        return tuple(chans)


def _parse_hierarchy(tokens: _Tokens) -> tuple[list[BvhJoint], list[tuple[int, tuple[float, float, float]]]]:
    """The joints (parents before children) and end sites (parent joint, offset) of a HIERARCHY section."""
    path = tokens.path
    tokens.expect("HIERARCHY")
    tokens.expect("ROOT")
    joints: list[BvhJoint] = []
    end_sites: list[tuple[int, tuple[float, float, float]]] = []
    stack: list[dict] = []  # open blocks, innermost last

    def open_block(kind: str, name: str, line: int, parent: int) -> None:
        t, l2 = tokens.take("{")
        if t != "{":
            raise HoloError(path, f"line {l2}: expected '{{' after {name}, got {t!r}")
        stack.append({"kind": kind, "name": name, "line": line, "offset": None, "channels": (),
                      "parent": parent, "index": None})

    def finish_joint(block: dict) -> int:
        # A joint gets its index at its first child or its close, once OFFSET and CHANNELS are known.
        if block["index"] is None:
            if block["offset"] is None:
                raise HoloError(path, f"line {block['line']}: joint {block['name']!r} has no OFFSET")
            joints.append(BvhJoint(block["name"], block["parent"], block["offset"], block["channels"],
                                   block["line"]))
            block["index"] = len(joints) - 1
        return block["index"]

    root_name, ln = tokens.take("root name")
    open_block("joint", root_name, ln, -1)
    while stack:
        tok, ln = tokens.take("'}'")
        block = stack[-1]
        up = tok.upper()
        if up == "OFFSET":
            block["offset"] = (tokens.number("OFFSET x"), tokens.number("OFFSET y"), tokens.number("OFFSET z"))
        elif block["kind"] == "end" and up != "}":
            raise HoloError(path, f"line {ln}: unexpected {tok!r} in an End Site")
        elif up == "CHANNELS":
            block["channels"] = tokens.channels()
        elif up == "JOINT":
            parent = finish_joint(block)
            name, n_ln = tokens.take("joint name")
            open_block("joint", name, n_ln, parent)
        elif up == "END":
            parent = finish_joint(block)
            site, s_ln = tokens.take("Site")
            if site.upper() != "SITE":
                raise HoloError(path, f"line {s_ln}: expected 'Site' after 'End', got {site!r}")
            open_block("end", "End Site", s_ln, parent)
        elif up == "}":
            stack.pop()
            if block["kind"] == "joint":
                finish_joint(block)
            elif block["offset"] is None:
                raise HoloError(path, f"line {block['line']}: End Site has no OFFSET")
            else:
                end_sites.append((block["parent"], block["offset"]))
        else:
            raise HoloError(path, f"line {ln}: unexpected {tok!r} in the hierarchy")
    if tokens.pos < len(tokens.toks):
        tok, ln = tokens.toks[tokens.pos]
        raise HoloError(path, f"line {ln}: unexpected {tok!r} after the ROOT block (one skeleton per file)")
    return joints, end_sites


def _motion_header(lines: list[str], motion_at: int, path) -> tuple[int, float, int]:
    fields: dict[str, tuple[str, int]] = {}
    i = motion_at + 1
    while i < len(lines) and len(fields) < 2:
        line = _COMMENT.sub("", lines[i]).strip()
        i += 1
        if not line:
            continue
        key, _, value = line.partition(":")
        key = key.strip().lower()
        if key not in ("frames", "frame time"):
            raise HoloError(path, f"line {i}: expected 'Frames:' and 'Frame Time:' after MOTION, "
                                  f"got {line[:40]!r}")
        fields[key] = (value.strip(), i)
    for key in ("frames", "frame time"):
        if key not in fields:
            raise HoloError(path, f"line {i}: MOTION section lacks '{key.title()}:'")
    (n_txt, n_ln), (dt_txt, dt_ln) = fields["frames"], fields["frame time"]
    if not n_txt.isdigit():
        raise HoloError(path, f"line {n_ln}: Frames must be a whole number, got {n_txt!r}")
    try:
        dt = float(dt_txt)
    except ValueError:
        raise HoloError(path, f"line {dt_ln}: Frame Time must be a number, got {dt_txt!r}") from None
    if not (math.isfinite(dt) and dt > 0):
        raise HoloError(path, f"line {dt_ln}: Frame Time must be > 0, got {dt_txt}")
    if int(n_txt) == 0:
        raise HoloError(path, f"line {n_ln}: zero frames")
    return int(n_txt), dt, i


def _motion_data(lines: list[str], start: int, n_channels: int, frames: int, path) -> np.ndarray:
    rows = [(i + 1, lines[i]) for i in range(start, len(lines))]
    if any("#" in s or "//" in s for _, s in rows):
        rows = [(ln, _COMMENT.sub("", s)) for ln, s in rows]
    rows = [(ln, s) for ln, s in rows if s.strip()]
    if len(rows) != frames:
        where = rows[-1][0] if rows else start
        raise HoloError(path, f"line {where}: Frames says {frames} but the file has {len(rows)} frame lines")
    try:
        data = np.loadtxt([s for _, s in rows], dtype=np.float64, ndmin=2, comments=None)
    except ValueError:
        data = None
    if data is None or data.shape[1] != n_channels:
        # The fast reader only says something is wrong; find the first offending line for the message.
        for ln, s in rows:
            values = s.split()
            if len(values) != n_channels:
                raise HoloError(path, f"line {ln}: {len(values)} values but the hierarchy declares "
                                      f"{n_channels} channels")
            for v in values:
                try:
                    float(v)
                except ValueError:
                    raise HoloError(path, f"line {ln}: {v!r} is not a number") from None
    if not np.isfinite(data).all():
        ln = rows[int(np.argwhere(~np.isfinite(data))[0][0])][0]
        raise HoloError(path, f"line {ln}: NaN or inf in the motion data")
    return data


# --- kinematics and conversion ----------------------------------------------------------------------------


def local_transforms(bvh: BvhFile) -> tuple[np.ndarray, np.ndarray, bool]:
    """Per-frame local translations (T, J, 3) and rotations (T, J, 4) in file units and axes.

    Also returns whether any non-root joint has position channels (else offsets are constant).
    """
    T, J = bvh.motion.shape[0], len(bvh.joints)
    trans = np.broadcast_to(np.array([j.offset for j in bvh.joints]), (T, J, 3)).copy()
    quat = np.zeros((T, J, 4))
    quat[..., 0] = 1.0
    angles = np.radians(bvh.motion)
    by_order: dict[str, tuple[list[int], list[list[int]]]] = {}
    col, moving = 0, False
    for j, joint in enumerate(bvh.joints):
        rot_cols, order = [], ""
        for c in joint.channels:
            axis, kind = _CHANNELS[c]
            if kind == "position":
                trans[:, j, "xyz".index(axis)] = bvh.motion[:, col]
                moving |= j > 0
            else:
                rot_cols.append(col)
                order += axis.upper()
            col += 1
        if order:
            group = by_order.setdefault(order, ([], []))
            group[0].append(j)
            group[1].append(rot_cols)
    for order, (idx, cols) in by_order.items():
        quat[:, idx] = euler_to_quat(angles[:, np.array(cols)], order)
    return trans, quat, moving


def euler_to_quat(angles: np.ndarray, order: str) -> np.ndarray:
    """Intrinsic rotations (..., n) rad about the axes of `order` (n letters, e.g. "ZYX") → (..., 4) wxyz.

    Same result as `rotations.quat_from_euler`, written out per axis because right-multiplying by an
    axis rotation touches only pairs of components; BVH import spends most of its FK time here.
    """
    half = 0.5 * np.moveaxis(angles, -1, 0)  # axis-major: each channel a contiguous block
    c, s = np.cos(half), np.sin(half)
    zero = np.zeros_like(half[0])
    # The first rotation alone, then each further one composed on the right.
    first = "XYZ".index(order[0])
    w, x, y, z = c[0], *(s[0] if k == first else zero for k in range(3))
    for i, axis in enumerate(order[1:], start=1):
        ci, si = c[i], s[i]
        if axis == "X":
            w, x, y, z = w * ci - x * si, w * si + x * ci, y * ci + z * si, z * ci - y * si
        elif axis == "Y":
            w, x, y, z = w * ci - y * si, x * ci - z * si, w * si + y * ci, x * si + z * ci
        else:
            w, x, y, z = w * ci - z * si, x * ci + y * si, y * ci - x * si, w * si + z * ci
    return np.stack([w, x, y, z], axis=-1)


def rest_positions(bvh: BvhFile) -> tuple[np.ndarray, np.ndarray]:
    """Rest-pose (all channels zero) joint positions (J, 3) and End Site positions (E, 3), file units."""
    pos = np.zeros((len(bvh.joints), 3))
    for j, joint in enumerate(bvh.joints):
        pos[j] = np.array(joint.offset) + (pos[joint.parent] if joint.parent >= 0 else 0.0)
    ends = np.array([pos[p] + np.array(off) for p, off in bvh.end_sites]).reshape(-1, 3)
    return pos, ends


_AXES = {"x": 0, "y": 1, "z": 2}


def _axis_vector(spec: str) -> np.ndarray:
    spec = spec.strip().lower()
    sign = -1.0 if spec.startswith("-") else 1.0
    axis = spec.lstrip("+-")
    if axis not in _AXES:
        raise ValueError(f"up axis must be x, y or z (optionally signed), got {spec!r}")
    v = np.zeros(3)
    v[_AXES[axis]] = sign
    return v


def _find(names: tuple[str, ...], words: tuple[str, ...]) -> int | None:
    return next((i for i, n in enumerate(names) if any(w in n.lower() for w in words)), None)


def _left_right_pairs(names: tuple[str, ...]) -> list[tuple[int, int]]:
    # "LeftArm"/"RightArm", "left_hip"/"right_hip", and CMU's "LHipJoint"/"RHipJoint".
    def key(name: str, side: str) -> str | None:
        low = name.lower()
        word = "left" if side == "L" else "right"
        if word in low:
            return low.replace(word, "", 1)
        if name[:1] == side and name[1:2].isupper():
            return low[1:]
        return None

    rights = {k: i for i, n in enumerate(names) if (k := key(n, "R")) is not None}
    return [(i, rights[k]) for i, n in enumerate(names) if (k := key(n, "L")) is not None and k in rights]


def rest_frame(bvh: BvhFile, up_axis: str | None = None) -> tuple[np.ndarray, str]:
    """The rotation (3, 3) whose rows are the rest pose's forward, left and up axes, and up as text.

    Up is `up_axis` if given, else the file axis closest to root → head (or feet → root); left comes from
    the left/right joint pair farthest apart; forward = left × up.
    """
    names = bvh.names
    rest, _ = rest_positions(bvh)
    profile = detect_skeleton(names)
    if up_axis is not None:
        up = _axis_vector(up_axis)
    else:
        head = names.index(profile.head) if profile else _find(names, ("head",))
        feet = [i for i, n in enumerate(names) if any(w in n.lower() for w in ("foot", "toe", "ankle"))]
        if head is not None and np.linalg.norm(rest[head] - rest[0]) > 0:
            d = rest[head] - rest[0]
        elif feet:
            d = rest[0] - rest[feet].mean(axis=0)
        else:
            d = np.array([0.0, 1.0, 0.0])  # the BVH convention when the skeleton cannot tell
        up = np.zeros(3)
        k = int(np.argmax(np.abs(d)))
        up[k] = np.sign(d[k])
    best, left = 0.0, None
    for i, j in _left_right_pairs(names):
        d = rest[i] - rest[j]
        d = d - up * (d @ up)
        if np.linalg.norm(d) > best + 1e-9:
            best, left = float(np.linalg.norm(d)), d
    if left is None:
        # No sides to go by: assume the usual BVH facing (+Z when Y is up).
        forward_guess = np.roll(up, 1) if abs(up[1]) < 0.5 else np.array([0.0, 0.0, 1.0])
        left = np.cross(up, forward_guess)
    left = left / np.linalg.norm(left)
    forward = np.cross(left, up)
    label = ("-" if up.sum() < 0 else "+") + "xyz"[int(np.argmax(np.abs(up)))]
    return np.stack([forward, left, up]), label


def detect_unit(bvh: BvhFile, extent: float) -> tuple[float, str]:
    """Metres per file unit: the skeleton profile's, if it gives a plausible height, else the common unit
    that makes the rest-pose extent closest to a typical human height."""
    profile = detect_skeleton(bvh.names)
    if profile is not None and profile.unit_m is not None:
        if _PLAUSIBLE_HEIGHT_M[0] <= extent * profile.unit_m <= _PLAUSIBLE_HEIGHT_M[1]:
            return profile.unit_m, f"profile:{profile.name}"
    if extent <= 0:
        return 1.0, "default"
    name = min(UNIT_CANDIDATES_M,
               key=lambda k: abs(math.log(extent * UNIT_CANDIDATES_M[k] / _TYPICAL_HEIGHT_M)))
    return UNIT_CANDIDATES_M[name], f"height:{name}"


def _snap_fps(frame_time: float) -> float:
    # "Frame Time: .0083333" means 120 fps; keep the exact rate when it is a whole number within rounding.
    fps = 1.0 / frame_time
    return float(round(fps)) if abs(fps - round(fps)) < 1e-4 * fps else fps


def bvh_to_motion(bvh: BvhFile, up_axis: str | None = None, unit_scale: float | None = None,
                  source: dict | None = None) -> HumanMotion:
    """World motion (Z-up, m) of a parsed BVH; `up_axis` ('y', '-z', ...) and `unit_scale` (m per unit)
    override what is detected from the skeleton."""
    try:
        rot, up_label = rest_frame(bvh, up_axis)
    except ValueError as e:
        raise HoloError((source or {}).get("source_file"), str(e)) from None
    rest, ends = rest_positions(bvh)
    pts = np.concatenate([rest, ends]) @ rot[2]
    extent = float(pts.max() - pts.min())
    if unit_scale is not None:
        if not (math.isfinite(unit_scale) and unit_scale > 0):
            raise HoloError((source or {}).get("source_file"), f"unit scale must be > 0, got {unit_scale:g}")
        unit, unit_source = float(unit_scale), "user"
    else:
        unit, unit_source = detect_unit(bvh, extent)

    trans, local, moving = local_transforms(bvh)
    offsets = np.array([j.offset for j in bvh.joints])
    # Conjugating by the rest frame re-expresses each world rotation in Z-up axes relative to the rest pose.
    r = matrix_to_quat(rot)
    conj = quat_left_matrix(r) @ quat_right_matrix(quat_conj(r))
    pos, quat = forward_kinematics(bvh.parents, offsets, trans[:, 0], local, trans if moving else None, conj)
    pos = (pos @ rot.T) * unit

    profile = detect_skeleton(bvh.names)
    fps = _snap_fps(bvh.frame_time)
    meta = {
        **(source or {}),
        "source_format": "bvh",
        "source_frames": int(bvh.motion.shape[0]),
        "skeleton": profile.name if profile else "bvh",
        "height_m": extent * unit,
        "height_source": "rest-pose vertical extent (joints and end sites)",
        "gender": "unknown",
        "betas": [],
        # The skeleton comes from the file itself, not from a fitted template.
        "body_model": "exact",
        "fps": fps,
        "fps_source": "Frame Time",
        "frame_time_s": bvh.frame_time,
        "up_axis": up_label,
        "up_axis_source": "user" if up_axis is not None else "skeleton",
        "unit_scale_m": unit,
        "unit_source": unit_source,
    }
    return HumanMotion(fps, bvh.names, bvh.parents, pos, quat, meta)


def load_bvh(path: str | os.PathLike, up_axis: str | None = None, unit_scale: float | None = None
             ) -> HumanMotion:
    """Parse and convert one BVH file."""
    path = Path(path)
    if not path.is_file():
        raise HoloError(path, "file not found")
    # latin-1 maps every byte, so a stray non-ASCII comment never stops a parse.
    text = path.read_text(encoding="latin-1")
    bvh = parse_bvh(text, path)
    source = {"source_file": str(path), "source_sha256": sha256_file(path)}
    return bvh_to_motion(bvh, up_axis, unit_scale, source)
