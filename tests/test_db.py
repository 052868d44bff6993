"""holo pack and MotionDB: lossless packing of the real clips, HoloMotion's own layout, resumable and
append-only packing, and the window sampler."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from cli.app import app
from holodata.catalog.clips import verify_database
from holodata.core import rotations as rot
from holodata.core.errors import HoloError
from holodata.core.files import sha256_file
from holodata.core.npzio import load_npz
from holodata.core.robot import g1
from holodata.formats.holonpz import write_holomotion_npz
from holodata.formats.motion import compute_body_states
from holodata.ingest.convert import convert_file
from holodata.pack.motiondb import MotionDB, read_manifest
from holodata.pack.writer import KnownInput, pack, parse_size
from tests.conftest import SHARED_DATA, requires_shared
from tests.helpers import holomotion_db, synthetic_npz

pytestmark = requires_shared
runner = CliRunner()
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def real_npz(tmp_path_factory) -> list[Path]:
    """The three Unitree LAFAN1 clips as HoloMotion NPZ at 50 fps."""
    out = tmp_path_factory.mktemp("npz")
    return [write_holomotion_npz(out / f"{f.stem}.npz", convert_file(f), g1())
            for f in sorted((SHARED_DATA / "g1_csv").glob("*.csv"))]


@pytest.fixture(scope="module")
def real_db(real_npz, tmp_path_factory) -> Path:
    db = tmp_path_factory.mktemp("db") / "db"
    result = pack(real_npz, db)  # with validation, as `holo pack` does
    assert not result.rejected and len(result.clips) == 3
    return db


def snapshot(db: Path) -> dict[str, tuple[bytes, int]]:
    """Bytes and mtime of the manifest and every shard."""
    files = [db / "manifest.json", *sorted((db / "shards").iterdir())]
    return {f.name: (f.read_bytes(), f.stat().st_mtime_ns) for f in files}


def test_real_clips_pack_losslessly_in_holomotions_layout(real_npz, real_db):
    manifest = read_manifest(real_db)
    assert [s["file"] for s in manifest["hdf5_shards"]] == ["shards/holomotion_000.h5"]
    assert manifest["dof_names"] == list(g1().joint_names) and manifest["chunks_t"] == 1024
    # Read it the way HoloMotion's loader does: manifest clips → shard file → [start, start + length).
    for path in real_npz:
        z = load_npz(path)
        clip = manifest["clips"][path.stem]
        assert clip["metadata"]["motion_fps"] == 50.0
        with h5py.File(real_db / manifest["hdf5_shards"][clip["shard"]]["file"], "r") as h:
            sl = slice(clip["start"], clip["start"] + clip["length"])
            assert np.array_equal(h["ref_dof_pos"][sl], z["ref_dof_pos"])
            assert np.array_equal(h["ref_root_pos"][sl], z["ref_global_translation"][:, 0])
            assert np.array_equal(h["ref_root_rot"][sl], z["ref_global_rotation_quat"][:, 0])  # x y z w
            ds = h["ref_dof_pos"]
            assert ds.dtype == np.float32 and ds.chunks == (1024, 29) and ds.maxshape == (None, 29)
            assert ds.compression == "lzf" and ds.shuffle
            g = h["clips"]
            assert {k: g[k].dtype for k in ("start", "length", "motion_key_id")} == {
                "start": np.int64, "length": np.int64, "motion_key_id": np.int64}
            i = clip["clip_idx"]
            assert g["start"][i] == clip["start"] and g["length"][i] == clip["length"]
            assert json.loads(g["metadata_json"][i].decode())["motion_key"] == path.stem
    with MotionDB(real_db) as db:
        for path in real_npz:
            z = load_npz(path)
            m = db.clip(path.stem)
            assert np.array_equal(m.dof_pos, z["ref_dof_pos"].astype(np.float64))
            assert np.array_equal(m.root_quat_w, rot.xyzw_to_wxyz(z["ref_global_rotation_quat"][:, 0]))
            assert m.fps == 50.0 and m.metadata["source_file"] == f"{path.stem}.csv"
        assert db.num_frames == sum(load_npz(p)["ref_dof_pos"].shape[0] for p in real_npz)


def test_rerun_over_a_complete_database_changes_nothing(real_npz, real_db):
    before = snapshot(real_db)
    result = pack(real_npz, real_db)
    assert result.up_to_date and result.written == ()
    assert snapshot(real_db) == before


def test_a_database_already_up_to_date_is_confirmed_without_loading_the_robot(tmp_path):
    # A rerun of holo run over a finished corpus packs nothing: it must not pay the robot model's load (a
    # second or so on the driver), so a process that could not load one still confirms the database.
    clips = [synthetic_npz(tmp_path / f"c{i}.npz", 120, i) for i in range(2)]
    pack(clips, tmp_path / "db", validate=False, with_bodies=True)
    child = "import sys; from holodata.pack.writer import pack; print(pack(sys.argv[2:], sys.argv[1], " \
            "validate=False, with_bodies=True).up_to_date)"
    env = {**os.environ, "HOLO_ROBOT_XML": str(tmp_path / "no_robot.xml"), "PYTHONPATH": str(REPO)}
    run = subprocess.run([sys.executable, "-c", child, str(tmp_path / "db"), *map(str, clips)], env=env,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and run.stdout.strip() == "True", run.stderr
    # Anything to pack still needs the model, and says so in one line.
    more = synthetic_npz(tmp_path / "c9.npz", 120, 9)
    run = subprocess.run([sys.executable, "-m", "cli.app", "pack", *map(str, clips), str(more), "--out",
                          str(tmp_path / "db")], env=env, capture_output=True, text=True, timeout=120, cwd=REPO)
    assert run.returncode == 1 and "robot MJCF not found" in run.stderr, run.stderr


def test_shards_written_in_parallel_from_inputs_the_caller_knows_are_the_same_bytes(tmp_path):
    clips = [synthetic_npz(tmp_path / f"c{i}.npz", 150 + 10 * i, i) for i in range(4)]
    known = {c: KnownInput(sha256_file(c), 150 + 10 * i) for i, c in enumerate(clips)}
    small = "400KB"  # a shard or two per clip
    pack(clips, tmp_path / "one", validate=False, with_bodies=True, shard_size=small)
    fast = pack(clips, tmp_path / "two", validate=False, with_bodies=True, shard_size=small, known=known,
                workers=2)

    def files(db: Path) -> dict[str, bytes]:
        return {name: data for name, (data, _) in snapshot(db).items()}

    assert len(fast.shards) >= 3 and files(tmp_path / "two") == files(tmp_path / "one")
    # Killed before its manifest: the shards on disk are kept (their metadata read back from them).
    (tmp_path / "two" / "manifest.json").unlink()
    again = pack(clips, tmp_path / "two", validate=False, with_bodies=True, shard_size=small, known=known)
    assert again.written == () and files(tmp_path / "two") == files(tmp_path / "one")


def test_inputs_the_caller_knows_are_taken_as_it_says_not_hashed_again(tmp_path):
    clip = synthetic_npz(tmp_path / "c0.npz", 150, 0)
    vouched = "0" * 64  # not the file's sha256: what the manifest records shows where it came from
    result = pack([clip], tmp_path / "db", validate=False, known={clip: KnownInput(vouched, 150)})
    assert [c.npz_sha256 for c in result.clips] == [vouched] and result.num_frames == 150


def test_the_manifest_carries_the_loaders_metadata_and_the_shard_the_whole(tmp_path):
    report = {"mean_err_mm": 21.4, "per_body_mean_err_mm": {"pelvis": 7.6}}  # what a retargeted clip carries
    clip = synthetic_npz(tmp_path / "c0.npz", 150, 0, extra_meta={"retarget": report, "source_file": "c0.bvh"})
    pack([clip], tmp_path / "db", validate=False, source="CMU")
    entry = read_manifest(tmp_path / "db")["clips"]["c0"]["metadata"]
    assert entry == {"motion_key": "c0", "motion_fps": 50.0, "num_frames": 150, "source_dataset": "CMU"}
    with MotionDB(tmp_path / "db") as db:
        assert db.clip(0).metadata["retarget"] == report and db.clip(0).metadata["source_file"] == "c0.bvh"
        assert db.clips[0].source == "CMU"


def test_sampled_windows_match_the_clips_and_full_clip_fk(real_db):
    with MotionDB(real_db) as db:
        w = db.sample_windows(6, 300, np.random.default_rng(0))
        assert set(w) == {"dof_pos", "dof_vel", "root_pos_w", "root_quat_w", "body_pos_w", "body_quat_w",
                          "body_lin_vel_w", "body_ang_vel_w", "clip_index", "start", "fps"}
        B = db.spec.num_bodies
        assert w["dof_pos"].shape == (6, 300, 29) and w["body_quat_w"].shape == (6, 300, B, 4)
        assert w["dof_pos"].dtype == np.float32 and w["fps"] == 50.0
        # Windows at the clip ends too: their velocities must equal the whole clip's one-sided ones.
        L = db.clips[0].length
        w2 = db.windows(np.array([0, 0]), np.array([0, L - 300]), 300)
        for out, k in ((w, range(6)), (w2, range(2))):
            for i in k:
                c, s = int(out["clip_index"][i]), int(out["start"][i])
                m = db.clip(c)
                full = compute_body_states(m, db.spec)
                sl = slice(s, s + 300)
                np.testing.assert_array_equal(out["dof_pos"][i], m.dof_pos[sl].astype(np.float32))
                np.testing.assert_allclose(out["root_quat_w"][i], m.root_quat_w[sl], atol=1e-7)
                np.testing.assert_allclose(out["body_pos_w"][i], full.body_pos_w[sl], atol=1e-5)
                np.testing.assert_allclose(out["body_lin_vel_w"][i], full.body_lin_vel_w[sl], atol=1e-4)
                np.testing.assert_allclose(out["body_ang_vel_w"][i], full.body_ang_vel_w[sl], atol=1e-3)
                np.testing.assert_allclose(out["dof_vel"][i], full.dof_vel[sl], atol=1e-4)
        # Uniform over windows: a clip weighs its number of window starts.
        p = db.window_probabilities(300)
        starts = np.array([c.length - 299 for c in db.clips], dtype=float)
        np.testing.assert_allclose(p, starts / starts.sum())


def test_the_frame_cache_returns_the_same_windows_and_stays_within_its_bytes(real_db):
    rng = np.random.default_rng(3)
    with MotionDB(real_db) as plain, MotionDB(real_db, frame_cache_bytes=1) as cached:
        clips = rng.integers(0, plain.num_clips, 12)
        starts = np.array([rng.integers(0, plain.clips[c].length - 200) for c in clips])
        # Both clip ends too, where time differences are one-sided.
        clips = np.concatenate([clips, [0, 0]])
        starts = np.concatenate([starts, [0, plain.clips[0].length - 200]])
        a, b = plain.windows(clips, starts, 200), cached.windows(clips, starts, 200)
        assert set(a) == set(b)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
            assert np.asarray(a[k]).dtype == np.asarray(b[k]).dtype, k
        # One byte holds no clip beyond the one being read: the least recently used are dropped.
        assert len(cached._frames) == 1


def test_stored_bodies_are_returned_as_stored(real_npz, tmp_path):
    db_dir = tmp_path / "bodies"
    pack(real_npz[:1], db_dir, with_bodies=True, validate=False)
    z = load_npz(real_npz[0])
    with MotionDB(db_dir) as db:
        assert db.has_bodies
        w = db.windows(np.array([0]), np.array([17]), 50)
        np.testing.assert_array_equal(w["body_pos_w"][0], z["ref_global_translation"][17:67])
        np.testing.assert_array_equal(w["body_quat_w"][0], rot.xyzw_to_wxyz(z["ref_global_rotation_quat"][17:67]))
        np.testing.assert_array_equal(w["dof_vel"][0], z["ref_dof_vel"][17:67])
        m = db.clip(0)
        np.testing.assert_array_equal(m.bodies.body_ang_vel_w, z["ref_global_angular_velocity"].astype(np.float64))


def test_source_mix_and_clip_weights(tmp_path):
    clips = tmp_path / "clips"
    clips.mkdir()
    amass = [synthetic_npz(clips / f"a{i}.npz", 400, i) for i in range(3)]
    lafan = [synthetic_npz(clips / "l0.npz", 1000, 9)]
    short = [synthetic_npz(clips / "s0.npz", 100, 10)]
    db_dir = tmp_path / "db"
    pack(amass + short, db_dir, validate=False, source="amass")
    assert read_manifest(db_dir)["dataset_id"] == "amass"  # where HoloMotion looks for it
    pack(lafan, db_dir, validate=False, source="lafan1", append=True)
    assert "dataset_id" not in read_manifest(db_dir)
    with MotionDB(db_dir) as db:
        assert db.sources() == {"amass": 4, "lafan1": 1}
        totals = db.source_totals()
        assert (totals["amass"].clips, totals["amass"].frames, totals["lafan1"].frames) == (4, 1300, 1000)
        assert totals["lafan1"].hours == pytest.approx(1000 / db.clips[-1].fps / 3600)
        shown = json.loads(runner.invoke(app, ["catalog", "show", str(db_dir), "--json"]).stdout.splitlines()[-1])
        assert shown["sources"] == {k: vars(v) for k, v in totals.items()}
        src = np.array([c.source for c in db.clips])
        p = db.window_probabilities(300, source_weights={"amass": 1.0, "lafan1": 1.0})
        assert p[src == "amass"].sum() == pytest.approx(0.5) and p[src == "lafan1"].sum() == pytest.approx(0.5)
        assert p[db.clip_info("s0").index] == 0.0  # shorter than the window
        w = db.weights_for({"a1": 0.0}, default=1.0)
        assert w.sum() == db.num_clips - 1
        draws = db.sample_windows(2000, 300, np.random.default_rng(1), bodies=False,
                                  source_weights={"amass": 3.0, "lafan1": 1.0}, clip_weights=w)
        drawn = src[draws["clip_index"]]
        assert 0.71 < (drawn == "amass").mean() < 0.79
        assert db.clip_info("a1").index not in draws["clip_index"]
        assert set(draws) == {"dof_pos", "root_pos_w", "root_quat_w", "clip_index", "start", "fps"}
        assert (draws["start"] + 300 <= np.array([c.length for c in db.clips])[draws["clip_index"]]).all()
        with pytest.raises(HoloError, match="no clip has 2000 frames"):
            db.window_probabilities(2000)
        with pytest.raises(HoloError, match="source 'omomo' has no clip"):
            db.window_probabilities(300, source_weights={"omomo": 1.0})


_FORKED_DB: MotionDB | None = None


def _sample(db: MotionDB | None = None) -> np.ndarray:
    db = db or _FORKED_DB
    return db.sample_windows(3, 100, np.random.default_rng(5), bodies=False)["dof_pos"]


def test_a_database_reads_in_forked_and_spawned_workers(real_db):
    import multiprocessing
    import pickle

    global _FORKED_DB
    with MotionDB(real_db) as db:
        here = _sample(db)  # the parent has open handles now, which a forked worker inherits
        _FORKED_DB = db
        with multiprocessing.get_context("fork").Pool(1) as pool:
            there = pool.apply(_sample)
        np.testing.assert_array_equal(here, there)
        np.testing.assert_array_equal(_sample(db), here)  # the parent's handles still work
        np.testing.assert_array_equal(_sample(pickle.loads(pickle.dumps(db))), here)  # what spawn does
    _FORKED_DB = None


def test_a_holomotion_database_opens_and_samples_with_fk(tmp_path):
    root = tmp_path / "hm"
    holomotion_db(root, {"walk_a": 400, "walk_b": 120})
    with MotionDB(root) as db:
        assert [c.motion_key for c in db.clips] == ["walk_a", "walk_b"] and not db.has_bodies
        assert db.sources() == {"unknown": 2}  # no dataset id: HoloMotion's loader calls it that too
        m = db.clip("walk_a")
        assert m.root_quat_w[10, 0] == pytest.approx(np.cos(0.3 * 10 / 50 / 2), abs=1e-6)  # x y z w → w x y z
        w = db.sample_windows(4, 300, np.random.default_rng(0))
        assert (w["clip_index"] == 0).all()  # walk_b is shorter than the window
        np.testing.assert_allclose(w["body_pos_w"][:, :, 0], w["root_pos_w"], atol=1e-6)  # pelvis = root
        np.testing.assert_allclose(np.abs((w["body_quat_w"][:, :, 0] * w["root_quat_w"]).sum(-1)), 1.0, atol=1e-6)
        np.testing.assert_allclose(w["body_lin_vel_w"][:, 5:-5, 0, 0], 0.5, atol=1e-4)
    assert verify_database(root) == (0, [], ('shards/holomotion_000.h5', 'shards/holomotion_001.h5'))
    result = runner.invoke(app, ["catalog", "show", str(root), "--json"])
    assert result.exit_code == 0 and json.loads(result.stdout.splitlines()[-1])["clips"] == 2


def test_append_adds_shards_and_never_rewrites_old_ones(tmp_path):
    clips = [synthetic_npz(tmp_path / f"c{i}.npz", 300, i) for i in range(6)]
    db_dir = tmp_path / "db"
    first = pack(clips[:3], db_dir, shard_size="60KB", validate=False)
    assert len(first.shards) == 3  # 300 frames × 144 B = 43 KB: two clips would not fit in 60 KB
    before = snapshot(db_dir)
    result = pack(clips[2:], db_dir, shard_size="60KB", validate=False, append=True)
    after = snapshot(db_dir)
    assert all(after[name] == before[name] for name in before if name != "manifest.json")
    assert [c.motion_key for c in result.clips] == [f"c{i}" for i in range(6)]
    assert [c.motion_key_id for c in result.clips] == list(range(6))
    assert len(result.written) == 3
    with MotionDB(db_dir) as db:
        np.testing.assert_array_equal(db.clip_arrays("c5")["ref_dof_pos"], load_npz(clips[5])["ref_dof_pos"])
    (tmp_path / "other").mkdir()
    changed = synthetic_npz(tmp_path / "other" / "c0.npz", 300, 99)
    result = pack([changed], db_dir, validate=False, append=True)
    assert "already in the database with different content" in result.rejected[0].reason
    with pytest.raises(HoloError, match="--append needs the same options"):
        pack([changed], db_dir, validate=False, append=True, compression="gzip")


def test_invalid_clips_are_listed_and_not_packed(real_npz, tmp_path):
    bad = synthetic_npz(tmp_path / "random.npz", 60, 0)  # body states contradict FK
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"not a zip")
    result = runner.invoke(app, ["pack", str(real_npz[1]), str(bad), str(broken), str(tmp_path / "gone.npz"),
                                 "--out", str(tmp_path / "db"), "--json"])
    assert result.exit_code == 1
    out = json.loads(result.stdout.splitlines()[-1])
    assert out["clips"] == 1
    reasons = {Path(r["file"]).name: r["reason"] for r in out["rejected"]}
    assert "disagree with FK" in reasons["random.npz"]
    assert "not a readable NPZ" in reasons["broken.npz"] and reasons["gone.npz"] == "file not found"
    # Remembered: the rerun does not validate them again, and says the same.
    again = pack([real_npz[1], bad, broken], tmp_path / "db")
    assert again.up_to_date and {Path(r.file).name for r in again.rejected} == {"random.npz", "broken.npz"}
    # Packed without validation, the bad clip gets in; a validating rebuild does not trust it.
    loose = pack([real_npz[1], bad], tmp_path / "loose", validate=False)
    assert len(loose.clips) == 2 and not loose.rejected
    strict = pack([real_npz[1], bad], tmp_path / "loose")
    assert [c.motion_key for c in strict.clips] == [real_npz[1].stem]
    assert "disagree with FK" in strict.rejected[0].reason


@pytest.mark.parametrize("args, message", [
    (["--shard-size", "lots"], "cannot read size 'lots'"),
    (["--compression", "zstd"], "compression must be one of lzf, gzip, none"),
])
def test_bad_options_give_one_line_errors(tmp_path, args, message):
    clip = synthetic_npz(tmp_path / "c.npz", 20, 0)
    result = runner.invoke(app, ["pack", str(clip), "--out", str(tmp_path / "db"), *args])
    assert result.exit_code == 1 and message in result.output
    assert len(result.output.strip().splitlines()) == 1 and "Traceback" not in result.output


def test_bad_databases_give_one_line_errors(tmp_path):
    with pytest.raises(HoloError, match="database folder not found"):
        MotionDB(tmp_path / "nothing")
    (tmp_path / "db").mkdir()
    (tmp_path / "db" / "manifest.json").write_text("{not json")
    with pytest.raises(HoloError, match="not valid JSON"):
        MotionDB(tmp_path / "db")
    (tmp_path / "db" / "manifest.json").write_text(json.dumps({"hdf5_shards": [{"file": "shards/x.h5"}],
                                                               "clips": {}}))
    with pytest.raises(HoloError, match="shard listed in the manifest is missing"):
        MotionDB(tmp_path / "db")
    assert parse_size("1GB") == 1 << 30 and parse_size("64KiB") == 65536


_PACK_CHILD = """
import sys
from holodata.pack.writer import pack
pack(sys.argv[2:], sys.argv[1], shard_size="512KB", with_bodies=True, validate=False)
"""


def test_interrupted_pack_keeps_the_old_database_and_the_rerun_completes(tmp_path):
    clips_dir = tmp_path / "clips"
    clips_dir.mkdir()
    clips = [synthetic_npz(clips_dir / f"k{i:02d}.npz", 600, i) for i in range(14)]
    db_dir = tmp_path / "db"
    pack(clips[:2], db_dir, shard_size="512KB", with_bodies=True, validate=False)
    old = snapshot(db_dir)
    old_manifest = read_manifest(db_dir)

    env = {**os.environ, "PYTHONPATH": str(REPO)}
    child = subprocess.Popen([sys.executable, "-c", _PACK_CHILD, str(db_dir), *map(str, clips[1:])], env=env,
                             cwd=REPO, stderr=subprocess.PIPE)
    listed = {Path(s["file"]).name for s in old_manifest["hdf5_shards"]}
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and child.poll() is None:
        if any(f.name not in listed and not f.name.startswith(".") for f in (db_dir / "shards").iterdir()):
            break
        time.sleep(0.005)
    child.send_signal(signal.SIGKILL)
    child.wait()
    assert child.returncode == -signal.SIGKILL, child.stderr.read().decode()[-2000:]

    # The old database is whole: same manifest, same shards, hashes verify, clips read.
    now = snapshot(db_dir)
    assert all(now[name] == old[name] for name in old)
    assert verify_database(db_dir)[1] == []
    with MotionDB(db_dir) as db:
        assert db.num_clips == 2
        np.testing.assert_array_equal(db.clip_arrays("k01")["ref_dof_pos"], load_npz(clips[1])["ref_dof_pos"])

    # The rerun finishes, reusing what was written, and gives the bytes of an uninterrupted pack.
    result = pack(clips[1:], db_dir, shard_size="512KB", with_bodies=True, validate=False)
    assert 0 < len(result.written) < len(result.shards)
    reference = pack(clips[1:], tmp_path / "reference", shard_size="512KB", with_bodies=True, validate=False)
    assert sorted(s["sha256"] for s in result.shards) == sorted(s["sha256"] for s in reference.shards)
    assert [(c.motion_key, c.start, c.length) for c in result.clips] == \
        [(c.motion_key, c.start, c.length) for c in reference.clips]
    assert verify_database(db_dir)[1] == []
    on_disk = {f.name for f in (db_dir / "shards").iterdir()}
    assert on_disk == {Path(s["file"]).name for s in result.shards}  # old and orphaned shards removed
    assert not on_disk & listed  # the new database never wrote over a file the old one listed
