"""A motion database exactly as HoloMotion's `pack_hdf5_v2` writes it, built from its documented layout."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from holodata.core.robot import g1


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
