"""What the tests share: robot motions, HoloMotion files and databases, human source files, tiny policies and
a scripted environment. Tests import them from here (or fixtures from conftest.py), never from each other.

Nothing here needs torch at import: the policy helpers import it when called.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np

from holodata.core import rotations as rot
from holodata.core.npzio import json_array, save_npz
from holodata.core.robot import g1
from holodata.formats.motion import RobotMotion
from holotrain.config import PolicyConfig
from tests.conftest import SHARED_DATA

# --- robot motions --------------------------------------------------------------------------------------


def spinning_motion(T=101, fps=50.0, rate=np.array([0.3, -0.2, 1.5]), vel=np.array([0.5, 0.1, 0.0])):
    """Root spinning at a constant world angular rate (rad/s) and moving at a constant velocity (m/s)."""
    t = np.arange(T) / fps
    quat = rot.quat_from_rotvec(t[:, None] * rate)
    pos = np.array([0.0, 0.0, 0.8]) + t[:, None] * vel
    dof = np.tile(g1().default_dof_pos, (T, 1)) + 0.1 * np.sin(t)[:, None]
    return RobotMotion(fps, pos, quat, dof)


def standing_motion(frames: int = 30, x: float = 0.0, fps: float = 50.0) -> RobotMotion:
    """The G1 standing still in its default pose on the floor at (x, 0), facing +X."""
    spec = g1()
    pos = np.tile([x, 0.0, spec.default_root_height], (frames, 1))
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (frames, 1))
    return RobotMotion(fps, pos, quat, np.tile(spec.default_dof_pos, (frames, 1)))


# --- HoloMotion files and databases ---------------------------------------------------------------------


def synthetic_npz(path: Path, frames: int, seed: int, fps: float = 50.0, extra_meta: dict | None = None) -> Path:
    """A schema-valid HoloMotion NPZ with random (not FK-consistent) states: for tests of storage only."""
    spec = g1()
    rng = np.random.default_rng(seed)
    B, J = spec.num_bodies, spec.num_dofs
    quat = rot.quat_normalize(rng.standard_normal((frames, B, 4)))
    f32 = lambda x: x.astype(np.float32)  # noqa: E731
    meta = {"motion_key": path.stem, "motion_fps": fps, "num_frames": frames, **(extra_meta or {})}
    save_npz(path, {
        "ref_dof_pos": f32(rng.uniform(-1, 1, (frames, J))), "ref_dof_vel": f32(rng.standard_normal((frames, J))),
        "ref_global_translation": f32(rng.standard_normal((frames, B, 3))),
        "ref_global_rotation_quat": f32(quat),
        "ref_global_velocity": f32(rng.standard_normal((frames, B, 3))),
        "ref_global_angular_velocity": f32(rng.standard_normal((frames, B, 3))),
        "metadata": json_array(meta),
    })
    return path


def holomotion_db(root: Path, clips: dict[str, int]) -> None:
    """One shard per clip; `clips` maps a name to its frame count.

    A name "folder/stem" is filed as HoloMotion's packer files `<input folder>/stem.npz`: under the manifest
    key "folder_stem", while the clip's metadata keeps the NPZ's own motion_key, the bare stem. Other names
    are both.
    """
    spec = g1()
    shards_dir = root / "shards"
    shards_dir.mkdir(parents=True)
    names = {name: (name.replace("/", "_"), name.rsplit("/", 1)[-1]) for name in clips}
    manifest = {"version": 1, "root": str(root), "hdf5_shards": [], "clips": {},
                "motion_keys": [key for key, _ in names.values()],
                "dof_names": list(spec.joint_names), "body_names": list(spec.body_names),
                "extended_body_names": list(spec.body_names),
                "array_names": ["ref_dof_pos", "ref_root_pos", "ref_root_rot"], "chunks_t": 1024,
                "compression": "lzf", "shard_target_mode": "uncompressed_nbytes", "shard_target_bytes": 1 << 31}
    for i, (name, T) in enumerate(clips.items()):
        key, stem = names[name]
        t = np.arange(T) / 50.0
        yaw = 0.3 * t
        dof = spec.default_dof_pos + 0.2 * np.sin(2 * np.pi * 0.5 * t)[:, None]
        root_pos = np.stack([0.5 * t, 0.1 * t, np.full(T, 0.78)], axis=1)
        quat_xyzw = np.stack([np.zeros(T), np.zeros(T), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)
        shard = f"holomotion_{i:03d}.h5"
        with h5py.File(shards_dir / shard, "w") as h:
            for ds, arr in (("ref_dof_pos", dof), ("ref_root_pos", root_pos), ("ref_root_rot", quat_xyzw)):
                d = h.create_dataset(ds, shape=(0, arr.shape[1]), maxshape=(None, arr.shape[1]),
                                     chunks=(1024, arr.shape[1]), compression="lzf", dtype=np.float32,
                                     shuffle=True)
                d.resize((T, arr.shape[1]))
                d[0:T, ...] = arr.astype(np.float32)
            meta = {"motion_key": stem, "motion_fps": 50.0, "num_frames": T}
            g = h.create_group("clips")
            g.create_dataset("start", data=np.asarray([0], dtype=np.int64))
            g.create_dataset("length", data=np.asarray([T], dtype=np.int64))
            g.create_dataset("motion_key_id", data=np.asarray([i], dtype=np.int64))
            g.create_dataset("metadata_json",
                             data=np.asarray([json.dumps(meta)], dtype=h5py.string_dtype("utf-8")))
        manifest["hdf5_shards"].append({"file": f"shards/{shard}", "num_clips": 1, "num_frames": T})
        manifest["clips"][key] = {"motion_key": key, "shard": i, "clip_idx": 0, "start": 0, "length": T,
                                  "available_arrays": manifest["array_names"], "metadata": meta}
    (root / "manifest.json").write_text(json.dumps(manifest, indent=2))


# --- human sources --------------------------------------------------------------------------------------

ROT6 = ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")


def bvh_text(joints, frames, frame_time=1 / 30, end_sites=None) -> str:
    """joints: [(name, parent, offset, channels)] in depth-first order; end_sites: {joint index: offset}."""
    end_sites = end_sites or {}
    children = {i: [c for c, j in enumerate(joints) if j[1] == i] for i in range(len(joints))}
    out = ["HIERARCHY"]

    def emit(i, depth):
        name, parent, off, chans = joints[i]
        pad = "  " * depth
        out.append(f"{pad}{'ROOT' if parent < 0 else 'JOINT'} {name}")
        out.append(f"{pad}{{")
        out.append(f"{pad}  OFFSET {off[0]} {off[1]} {off[2]}")
        out.append(f"{pad}  CHANNELS {len(chans)} {' '.join(chans)}")
        for c in children[i]:
            emit(c, depth + 1)
        if i in end_sites:
            e = end_sites[i]
            out.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {e[0]} {e[1]} {e[2]}",
                        f"{pad}  }}"])
        out.append(f"{pad}}}")

    emit(0, 0)
    out += ["MOTION", f"Frames: {len(frames)}", f"Frame Time: {frame_time}"]
    out += [" ".join(f"{v:.6f}" for v in row) for row in frames]
    return "\n".join(out) + "\n"


# A small Y-up humanoid in centimetres facing +Z, with three different rotation orders.
HUMANOID = [
    ("Hips", -1, (0, 0, 0), ROT6),
    ("LeftUpLeg", 0, (10, -5, 0), ("Zrotation", "Xrotation", "Yrotation")),
    ("LeftLeg", 1, (0, -40, 0), ("Xrotation", "Yrotation", "Zrotation")),
    ("LeftFoot", 2, (0, -40, 0), ("Zrotation", "Yrotation", "Xrotation")),
    ("RightUpLeg", 0, (-10, -5, 0), ("Zrotation", "Xrotation", "Yrotation")),
    ("RightLeg", 4, (0, -40, 0), ("Xrotation", "Yrotation", "Zrotation")),
    ("RightFoot", 5, (0, -40, 0), ("Zrotation", "Yrotation", "Xrotation")),
    ("Spine", 0, (0, 20, 0), ("Yrotation", "Xrotation", "Zrotation")),
    ("Head", 7, (0, 30, 0), ("Zrotation", "Yrotation", "Xrotation")),
]
HUMANOID_ENDS = {3: (0, -5, 10), 6: (0, -5, 10), 8: (0, 10, 0)}


def humanoid_frames(T=5, seed=0):
    """T random frames of `HUMANOID`'s channels, rounded as a file holds them."""
    rng = np.random.default_rng(seed)
    frames = rng.uniform(-60, 60, size=(T, 6 + 3 * 8))
    frames[:, :3] = rng.uniform(-50, 50, size=(T, 3)) + [0, 90, 0]
    return frames.round(6)  # what the file holds


def amass_file(path: Path, T=30, width=156, seed=0, **override) -> Path:
    """An AMASS NPZ of T random frames at 60 fps (pose width 156: SMPL-H); `override` replaces or, with None,
    drops arrays."""
    rng = np.random.default_rng(seed)
    poses = 0.2 * rng.normal(size=(T, width))
    poses[:, :3] = [np.pi / 2, 0.0, 0.0]  # upright in the Z-up world
    arrays = {"poses": poses, "trans": np.tile([0.0, 0.0, 0.95], (T, 1)) + 0.01 * rng.normal(size=(T, 3)),
              "betas": rng.normal(size=16), "gender": np.array("female"), "mocap_framerate": np.array(60.0)}
    arrays.update(override)
    np.savez(path, **{k: v for k, v in arrays.items() if v is not None})
    return path


# --- policies and a scripted environment ----------------------------------------------------------------

# The policy of the policy and export tests: every part present, each as small as it goes.
TINY = PolicyConfig.compact(
    obs_dim=40, ref_slice=(10, 40), priv_dim=7, d_model=32, n_heads=4, n_kv_heads=2, context=8,
    token_hidden=64, router_hidden=64, n_experts=8, expert_hidden=16, shared_hidden=16, head_hidden=32,
    critic_hidden=(32, 32), n_contact_bodies=2, n_key_bodies=3,
)


def make_policy(cfg: PolicyConfig = TINY, seed: int = 0):
    """A policy of `cfg` with seeded weights and non-trivial normaliser statistics, in eval mode."""
    import torch

    from holotrain.policy import Policy

    torch.manual_seed(seed)
    policy = Policy(cfg)
    # Non-trivial statistics, so that the normaliser is part of what is compared.
    policy.normalizer.mean.normal_()
    policy.normalizer.var.uniform_(0.5, 2.0)
    return policy.eval()


# The policy of the PPO tests: three actions, so that rollouts are small.
TINY_PPO = PolicyConfig(obs_dim=20, ref_slice=(10, 20), priv_dim=6, num_actions=3, d_model=16, n_heads=2,
                        n_kv_heads=1, context=8, token_hidden=16, n_experts=4, expert_hidden=8, top_k=2,
                        shared_hidden=8, router_hidden=16, head_hidden=16, critic_hidden=(16, 16),
                        n_contact_bodies=2, n_key_bodies=3)


class ScriptedEnv:
    """Random observations, episode ends at scripted (env, step) pairs; the final critic observation
    of a step is distinct from the post-reset one so that bootstrapping can be checked."""

    def __init__(self, n: int, terminate: set, truncate: set, cfg: PolicyConfig = TINY_PPO, seed: int = 0):
        self.num_envs, self.cfg = n, cfg
        self.terminate, self.truncate = terminate, truncate
        self.rng = np.random.default_rng(seed)
        self.t = 0
        self.finals = []

    def _obs(self):
        from holotrain.env import AuxTargets as EnvAux
        from holotrain.env import Observation

        n, c = self.num_envs, self.cfg
        aux = EnvAux(self.rng.normal(size=(n, 3)), (self.rng.random((n, c.n_contact_bodies)) > 0.5) * 1.0,
                     self.rng.normal(size=(n, c.n_key_bodies, 3)), self.rng.normal(size=(n, c.n_key_bodies, 3)))
        return Observation(self.rng.normal(size=(n, c.obs_dim)), self.rng.normal(size=(n, c.obs_dim + c.priv_dim)),
                           aux)

    def reset(self):
        return self._obs()

    def step(self, action: np.ndarray):
        assert action.shape == (self.num_envs, self.cfg.num_actions)
        term = np.array([(i, self.t) in self.terminate for i in range(self.num_envs)])
        trunc = np.array([(i, self.t) in self.truncate for i in range(self.num_envs)])
        nxt, final = self._obs(), self._obs()
        self.finals.append(final.critic_obs)
        self.t += 1
        done = term | trunc
        return SimpleNamespace(obs=nxt.obs, critic_obs=nxt.critic_obs, aux=nxt.aux,
                               final_critic_obs=np.where(done[:, None], final.critic_obs, nxt.critic_obs),
                               reward=self.rng.normal(size=self.num_envs), terminated=term, truncated=trunc,
                               done=done, episode_return=np.zeros(self.num_envs),
                               episode_length=np.full(self.num_envs, self.t),
                               reward_terms={"alive": np.ones(self.num_envs)})


def tiny_policy(seed: int = 0):
    """A `TINY_PPO` policy with seeded weights."""
    import torch

    from holotrain.policy import Policy

    torch.manual_seed(seed)
    return Policy(TINY_PPO)


# --- training runs ----------------------------------------------------------------------------------------

WALK_CSV = SHARED_DATA / "g1_csv" / "walk1_subject1.csv"

# A policy of the environment's observation layout, but a few thousand parameters wide.
TINY_TOML = """
preset = "compact"
save_every = 2

[ppo]
rollout_steps = 4
epochs = 1
minibatches = 2

[policy]
d_model = 16
n_heads = 2
n_kv_heads = 1
token_hidden = 32
n_experts = 4
expert_hidden = 8
shared_hidden = 8
router_hidden = 32
head_hidden = 16
critic_hidden = [32, 32]

[env]
num_envs = 2
num_threads = 1
"""


def tiny_config(tmp_path, **overrides):
    """The compact preset at the sizes of TINY_TOML (a TOML file in `tmp_path`), with top-level overrides."""
    from holotrain import train

    path = tmp_path / "tiny.toml"
    path.write_text(TINY_TOML)
    return train.load_config(path, **overrides)


def assert_same(a, b, where=""):
    """Nested dicts of tensors and plain values equal bit for bit (checkpoints, states); `where` names the key."""
    import torch

    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b), where
    else:
        assert a == b, where


def policy_files(folder: Path, seed: int) -> tuple[Path, Path]:
    """An untrained compact policy (weights from `seed`), saved as a checkpoint and exported to ONNX in
    `folder`: (policy.pt, policy.onnx)."""
    import torch

    from holotrain.export import export_onnx
    from holotrain.policy import Policy, save_policy

    torch.manual_seed(seed)
    policy = Policy(PolicyConfig.compact()).eval()
    ckpt, onnx_path = folder / "policy.pt", folder / "policy.onnx"
    save_policy(policy, ckpt)
    export_onnx(policy, onnx_path)
    return ckpt, onnx_path
