"""A damaged database is refused: one flipped byte in a shard, in a data chunk or the header, stops every
command that opens it, with one line naming the shard, even when the file's mtime is set back."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from cli.app import app
from holodata.core.errors import HoloError
from holodata.core.npzio import load_npz
from holodata.pack import integrity
from holodata.pack.motiondb import MotionDB, read_manifest
from holodata.pack.writer import pack
from tests.helpers import holomotion_db, synthetic_npz

runner = CliRunner()


def packed(tmp_path: Path, n: int = 2) -> tuple[list[Path], Path]:
    clips = [synthetic_npz(tmp_path / "clips" / f"c{i}.npz", 200, i) for i in range(n + 1)]
    db = tmp_path / "db"
    pack(clips[:n], db, validate=False)
    return clips, db


def flip(shard: Path, where: str, keep_mtime: bool = False) -> None:
    """Invert one byte of the shard: in its first data chunk, or in the HDF5 superblock (the file's header)."""
    with h5py.File(shard, "r") as f:
        chunk = f["ref_root_rot"].id.get_chunk_info(0)
        offset = chunk.byte_offset + chunk.size // 2 if where == "chunk" else 20
    st = shard.stat()
    with open(shard, "r+b") as f:
        f.seek(offset)
        byte = f.read(1)
        f.seek(offset)
        f.write(bytes([byte[0] ^ 0xFF]))
    if keep_mtime:
        os.utime(shard, ns=(st.st_atime_ns, st.st_mtime_ns))


def one_line(output: str) -> str:
    lines = [ln for ln in output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in output, output
    return lines[0]


@pytest.mark.parametrize("where", ["chunk", "header"])
def test_a_flipped_byte_is_refused_by_every_command_that_opens_the_database(where, tmp_path):
    clips, db = packed(tmp_path)
    MotionDB(db).close()  # intact: opens
    shard = db / read_manifest(db)["hdf5_shards"][0]["file"]
    flip(shard, where)
    with pytest.raises(HoloError, match="shard is corrupted"):
        MotionDB(db)
    for args in (["eval", "--policy", "kinematic", "--motions", str(db), "--out", str(tmp_path / "eval")],
                 ["train", "--db", str(db), "--out", str(tmp_path / "run"), "--iterations", "1"],
                 ["pack", str(clips[-1]), "--out", str(db), "--append", "--no-validate"]):
        res = runner.invoke(app, args)
        assert res.exit_code == 1, (args[0], res.output)
        line = one_line(res.output)
        assert str(shard) in line and "corrupted" in line, (args[0], line)


def test_a_re_open_is_cheap_and_a_restored_mtime_does_not_hide_an_edit(tmp_path, monkeypatch):
    monkeypatch.setenv(integrity.CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.setattr(integrity, "RACY_NS", 20_000_000)  # the shard's ctime need only be 20 ms old
    _, db = packed(tmp_path)
    time.sleep(0.05)
    hashed = []
    real = integrity.sha256_file
    monkeypatch.setattr(integrity, "sha256_file", lambda p: hashed.append(p) or real(p))
    MotionDB(db).close()
    assert len(hashed) == 1 and integrity.cache_path().is_file()
    integrity._verified.clear()  # as in a new process: only the cache file remembers
    MotionDB(db).close()
    assert len(hashed) == 1  # not hashed again
    shard = db / read_manifest(db)["hdf5_shards"][0]["file"]
    before = shard.stat()
    flip(shard, "chunk", keep_mtime=True)
    after = shard.stat()
    assert (after.st_size, after.st_mtime_ns) == (before.st_size, before.st_mtime_ns)
    with pytest.raises(HoloError, match="shard is corrupted"):
        MotionDB(db)


def test_a_rebuild_rewrites_a_damaged_shard(tmp_path):
    clips, db = packed(tmp_path)
    shard = db / read_manifest(db)["hdf5_shards"][0]["file"]
    flip(shard, "chunk")
    result = pack(clips[:2], db, validate=False)
    assert not result.up_to_date and result.written
    assert not shard.exists()  # written again under a new name, the damaged file removed
    with MotionDB(db) as d:
        for clip in clips[:2]:
            np.testing.assert_array_equal(d.clip_arrays(clip.stem)["ref_dof_pos"], load_npz(clip)["ref_dof_pos"])



def test_a_foreign_database_has_nothing_to_verify_until_its_checksums_are_recorded(tmp_path):
    db = tmp_path / "hm"
    holomotion_db(db, {"walk_a": 120, "walk_b": 80})
    files = sorted(p for p in db.rglob("*") if p.is_file())
    before = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in files}
    res = runner.invoke(app, ["catalog", "verify", str(db)])
    assert res.exit_code == 3, res.output
    assert f"{db}: 2 shard(s) have no recorded sha256" in res.output and "nothing to verify them against" in \
        res.output and f"holo catalog verify --record {db}" in res.output
    res = runner.invoke(app, ["catalog", "verify", str(db), "--record", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout.splitlines()[-1]) == {"recorded": 2, "sidecar": str(db / integrity.SIDECAR)}
    assert {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in files} == before  # its own files untouched
    res = runner.invoke(app, ["catalog", "verify", str(db)])
    assert res.exit_code == 0 and "2 file(s) hashed, 0 problem(s)" in res.output, res.output
    res = runner.invoke(app, ["catalog", "verify", str(db), "--record"])
    assert res.exit_code == 1 and "already records" in one_line(res.output)

    shard = db / "shards" / "holomotion_001.h5"
    flip(shard, "chunk", keep_mtime=True)
    res = runner.invoke(app, ["catalog", "verify", str(db)])
    assert res.exit_code == 1 and "shards/holomotion_001.h5: changed" in res.output, res.output
    with pytest.raises(HoloError, match=f"corrupted: .*{integrity.SIDECAR} records"):
        MotionDB(db)
    flip(shard, "chunk", keep_mtime=True)  # flipped back
    MotionDB(db).close()

    # Packed again in place (a new manifest): the recorded sums are not taken for the new database's.
    (db / "manifest.json").write_text((db / "manifest.json").read_text() + "\n")
    with pytest.raises(HoloError, match=f"manifest.json: changed since its checksums were recorded in "
                                        f"{integrity.SIDECAR}"):
        MotionDB(db)
    res = runner.invoke(app, ["catalog", "verify", str(db)])
    assert res.exit_code == 1 and "changed since its checksums were recorded" in res.output, res.output
    # holo packing over it records the hashes in its own manifest and drops the sidecar.
    pack([synthetic_npz(tmp_path / "c.npz", 100, 0)], db, validate=False)
    assert not (db / integrity.SIDECAR).exists()
    MotionDB(db).close()
