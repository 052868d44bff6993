"""The Parquet clip catalog, holo catalog show|query|verify, and the source manifests in catalogs/."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.app import app
from holodata.catalog.clips import (
    clip_row,
    config_hash,
    query,
    read_catalog,
    rows_to_table,
    summarize,
    verify_catalog,
    write_catalog,
)
from holodata.catalog.sources import load_sources
from holodata.core.errors import HoloError
from holodata.core.files import sha256_file
from tests.conftest import requires_shared

runner = CliRunner()


def _rows(tmp_path: Path) -> list[dict]:
    """Three clips from two sources, each with a source file and two artifacts inside the run folder."""
    rows = []
    specs = [("walk", "lafan1", "CC BY-NC-ND 4.0", 1500, "accept", {"jitter": 0.1, "skate": 0.02}),
             ("jump", "amass", "AMASS licence", 3000, "reject", {"jitter": 0.9}),
             ("sit", "amass", "AMASS licence", 900, "warn", {"jitter": 0.3, "penetration": 0.01})]
    for clip, source, licence, frames, decision, scores in specs:
        src = tmp_path / "raw" / f"{clip}.bvh"
        src.parent.mkdir(exist_ok=True)
        src.write_text(f"raw {clip}")
        arts = {}
        for stage in ("human", "robot"):
            f = tmp_path / stage / f"{clip}.npz"
            f.parent.mkdir(exist_ok=True)
            f.write_bytes(f"{stage} {clip}".encode())
            arts[stage] = f
        rows.append(clip_row(clip_id=clip, source_dataset=source, licence=licence, source_file=src,
                             importer="bvh", importer_params={"fps": 50.0, "scale": 0.01},
                             retarget_config={"solver": "mink", "iterations": 3}, num_frames=frames, fps=50.0,
                             decision=decision, score=1.0 - scores["jitter"], scores=scores,
                             reasons=[] if decision == "accept" else ["jitter"], artifacts=arts,
                             extra={"retarget_iterations": frames // 2}, code="holo test",
                             root=tmp_path))
    return rows


def test_rows_round_trip_with_dynamic_columns(tmp_path):
    rows = _rows(tmp_path)
    path = write_catalog(rows, tmp_path / "catalog.parquet")
    table = read_catalog(path)
    assert table.column_names[:3] == ["clip_id", "source_dataset", "licence"]
    assert {"score_jitter", "score_skate", "score_penetration", "artifact_human", "artifact_human_sha256",
            "artifact_robot", "artifact_robot_sha256", "retarget_iterations"} <= set(table.column_names)
    walk = table.to_pylist()[0]
    assert walk["artifact_robot"] == "robot/walk.npz"  # relative to the catalog's folder
    assert walk["artifact_robot_sha256"] == sha256_file(tmp_path / "robot" / "walk.npz")
    assert walk["source_sha256"] == sha256_file(tmp_path / "raw" / "walk.bvh")
    assert walk["retarget_config_sha256"] == config_hash({"iterations": 3, "solver": "mink"})
    assert json.loads(walk["importer_params"]) == {"fps": 50.0, "scale": 0.01}
    assert walk["duration_s"] == 30.0 and walk["accepted"]
    assert table.to_pylist()[1]["score_skate"] is None and not table.to_pylist()[1]["accepted"]
    with pytest.raises(HoloError, match="clip_id 'walk' appears in more than one row"):
        write_catalog(rows + rows[:1], tmp_path / "dup.parquet")


def test_the_same_clips_give_the_same_catalog_bytes(tmp_path):
    # No timestamps or timings in a row: a catalog can be compared, and hashed, across runs and machines.
    first = write_catalog(_rows(tmp_path), tmp_path / "a.parquet").read_bytes()
    assert write_catalog(_rows(tmp_path), tmp_path / "b.parquet").read_bytes() == first


def _many_rows(n: int, payload: int = 2000):
    """`n` rows made one at a time (a generator), each carrying `payload` characters of reasons: what a
    corpus-sized run hands the catalog."""
    for i in range(n):
        yield clip_row(clip_id=f"clip{i:06d}", source_dataset="amass", licence="AMASS licence",
                       source_file=f"/corpus/clip{i:06d}.npz", source_sha256="0" * 64, importer="retarget",
                       num_frames=100 + i, fps=50.0, decision="accept", score=0.5, scores={"jitter": i * 1e-3},
                       reasons=["x" * payload], artifacts={"robot": f"/run/robot/clip{i:06d}.npz"},
                       artifact_sha256={"robot": "1" * 64}, extra={"ok": True, "error": None}, code="holo test")


def _peak_bytes_writing(n: int, path: Path, batch_rows: int) -> int:
    import tracemalloc

    tracemalloc.start()
    try:
        write_catalog(_many_rows(n), path, batch_rows=batch_rows)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_the_catalog_is_written_streaming_one_batch_of_rows_in_memory(tmp_path):
    import pyarrow.parquet as pq

    batch = 400
    one = _peak_bytes_writing(batch, tmp_path / "one.parquet", batch)
    eight = _peak_bytes_writing(8 * batch, tmp_path / "eight.parquet", batch)
    # Holding every row would take about eight times one batch's memory; streamed, only the clip ids grow.
    assert eight < 1.5 * one, (one, eight)
    got = pq.ParquetFile(tmp_path / "eight.parquet")
    assert got.metadata.num_row_groups == 8
    assert got.read().to_pylist() == rows_to_table(list(_many_rows(8 * batch))).to_pylist()
    # Batches do not change a small catalog's bytes: one row group, as a whole-table write gives.
    write_catalog(_many_rows(30), tmp_path / "whole.parquet")
    write_catalog(_many_rows(30), tmp_path / "batched.parquet", batch_rows=7)
    assert pq.read_table(tmp_path / "batched.parquet").equals(pq.read_table(tmp_path / "whole.parquet"))


def test_an_extra_column_is_typed_over_every_batch(tmp_path):
    import pyarrow as pa

    def rows(values):
        return [clip_row(clip_id=f"c{i}", source_dataset="a", licence="l", source_file="/x", source_sha256="0",
                         importer="convert", extra={"value": v}, code="holo test") for i, v in enumerate(values)]

    path = write_catalog(rows([None, None, 3, 4, 2.5]), tmp_path / "c.parquet", batch_rows=2)
    table = read_catalog(path)
    assert table.schema.field("value").type == pa.float64()
    assert table.column("value").to_pylist() == [None, None, 3.0, 4.0, 2.5]
    with pytest.raises(HoloError, match="catalog field 'value' mixes value types"):
        write_catalog(rows(["a", "b", 1]), tmp_path / "bad.parquet", batch_rows=2)
    assert not (tmp_path / "bad.parquet").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.parquet"]  # no spool or temporary left


def test_summary_by_source(tmp_path):
    table = read_catalog(write_catalog(_rows(tmp_path), tmp_path / "catalog.parquet"))
    s = {r.source_dataset: r for r in summarize(table)}
    assert s["amass"].clips == 2 and s["amass"].hours == pytest.approx(3900 / 50 / 3600)
    assert s["amass"].accepted_clips == 1 and s["amass"].accepted_share == 0.5  # warn is kept, reject is not
    assert s["all"].clips == 3 and s["all"].accepted_hours == pytest.approx(2400 / 50 / 3600)
    result = runner.invoke(app, ["catalog", "show", str(tmp_path / "catalog.parquet"), "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout.splitlines()[-1])[-1]["accepted_share"] == pytest.approx(2 / 3)


def test_filter_queries(tmp_path):
    table = read_catalog(write_catalog(_rows(tmp_path), tmp_path / "catalog.parquet"))
    ids = lambda t: t.column("clip_id").to_pylist()  # noqa: E731
    assert ids(query(table, "source_dataset == 'amass' and score_jitter < 0.5")) == ["sit"]
    assert ids(query(table, "accepted and source_dataset in ['lafan1', 'omomo']")) == ["walk"]
    assert ids(query(table, "0.2 < score_jitter <= 0.9 and not is_null(score_penetration)")) == ["sit"]
    assert ids(query(table, "num_frames / fps > 40")) == ["jump"]
    with pytest.raises(HoloError, match="no column 'scor'"):
        query(table, "scor > 1")
    with pytest.raises(HoloError, match="cannot parse filter"):
        query(table, "score >")
    with pytest.raises(HoloError, match="unsupported syntax"):
        query(table, "__import__('os')")
    result = runner.invoke(app, ["catalog", "query", str(tmp_path / "catalog.parquet"), "decision == 'warn'",
                                 "--columns", "clip_id,score", "--json", "--out", str(tmp_path / "warn.parquet")])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout.splitlines()[-1]) == [{"clip_id": "sit", "score": pytest.approx(0.7)}]
    assert ids(read_catalog(tmp_path / "warn.parquet")) == ["sit"]
    bad = runner.invoke(app, ["catalog", "query", str(tmp_path / "catalog.parquet"), "x ==", "--json"])
    assert bad.exit_code == 1 and len(bad.output.strip().splitlines()) == 1


def test_sql_queries_when_duckdb_is_installed(tmp_path):
    pytest.importorskip("duckdb")
    write_catalog(_rows(tmp_path), tmp_path / "catalog.parquet")
    result = runner.invoke(app, ["catalog", "query", str(tmp_path / "catalog.parquet"), "--sql", "--json",
                                 "SELECT source_dataset, count(*) AS n FROM catalog GROUP BY 1 ORDER BY 1"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout.splitlines()[-1]) == [{"source_dataset": "amass", "n": 2},
                                                          {"source_dataset": "lafan1", "n": 1}]


def test_verify_names_missing_and_changed_artifacts(tmp_path):
    path = write_catalog(_rows(tmp_path), tmp_path / "catalog.parquet")
    assert verify_catalog(path) == (6, [])
    (tmp_path / "human" / "sit.npz").unlink()
    (tmp_path / "robot" / "walk.npz").write_bytes(b"robot walk!")
    checked, problems = verify_catalog(path)
    assert checked == 6
    assert [(p.path, p.kind, p.clip_ids) for p in problems] == [("human/sit.npz", "missing", ("sit",)),
                                                                ("robot/walk.npz", "changed", ("walk",))]
    result = runner.invoke(app, ["catalog", "verify", str(path)])
    assert result.exit_code == 1
    assert "human/sit.npz: missing" in result.output and "robot/walk.npz: changed" in result.output


@requires_shared
def test_verify_catches_one_flipped_byte_in_a_shard(tmp_path):
    from holodata.pack.writer import pack
    from tests.helpers import synthetic_npz

    clips = [synthetic_npz(tmp_path / f"c{i}.npz", 200, i) for i in range(3)]
    db = tmp_path / "run" / "db"
    result = pack(clips, db, validate=False, source="lafan1")
    # A pipeline-style catalog: each clip row names the shard holding it (`<name>_path` + `<name>_sha256`).
    rows = [{**clip_row(clip_id=c.motion_key, source_dataset="lafan1", licence="CC BY-NC-ND 4.0",
                        source_file=tmp_path / f"{c.motion_key}.npz", importer="holomotion-npz",
                        num_frames=c.length, fps=c.fps, decision="accept", code="holo test"),
             "db_shard_path": f"db/{c.shard_file}",
             "db_shard_sha256": next(s["sha256"] for s in result.shards if s["file"] == c.shard_file)}
            for c in result.clips]
    catalog = write_catalog(rows, tmp_path / "run" / "catalog.parquet")
    for target in (catalog, db):
        ok = runner.invoke(app, ["catalog", "verify", str(target)])
        assert ok.exit_code == 0, ok.output
    shard = db / result.shards[0]["file"]
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0x01
    shard.write_bytes(bytes(data))
    for target in (catalog, db):
        bad = runner.invoke(app, ["catalog", "verify", str(target)])
        assert bad.exit_code == 1
        assert "holomotion_000.h5: changed" in bad.output and "c0, c1, c2" in bad.output


def test_bad_catalogs_give_one_line_errors(tmp_path):
    (tmp_path / "x.parquet").write_text("not parquet")
    for args in (["show", str(tmp_path / "none.parquet")], ["show", str(tmp_path / "x.parquet")],
                 ["verify", str(tmp_path / "none.parquet")]):
        result = runner.invoke(app, ["catalog", *args])
        assert result.exit_code == 1 and len(result.output.strip().splitlines()) == 1, result.output
        assert "Traceback" not in result.output


def test_source_manifests_follow_the_report(monkeypatch, tmp_path):
    sources = load_sources()
    training = {k: s.expected_hours for k, s in sources.items() if s.suite == "training"}
    evaluation = {k: s.expected_hours for k, s in sources.items() if s.suite == "evaluation"}
    assert training == {"motionmillion": 2000.0, "amass": 40.0, "lafan1": 4.6, "pico_vr": 10.0, "noitom": 10.0}
    assert evaluation == {"omomo": 9.0, "humanact12": 1.6, "twist2": 0.28, "tiktokdance": 1.0,
                          "inertialteleop": 0.6}
    assert sources["lafan1"].licence == "CC BY-NC-ND 4.0" and sources["noitom"].capture_device.startswith("Noitom")
    with pytest.raises(HoloError, match="HOLO_SOURCE_AMASS=/path"):
        sources["amass"].require_local()

    local = tmp_path / "local.toml"
    local.write_text(f'[paths]\namass = "{tmp_path}"\nlafan1 = "{tmp_path / "missing"}"\n')
    monkeypatch.setenv("HOLO_SOURCE_OMOMO", str(tmp_path / "omomo"))
    sources = load_sources(local=local)
    assert sources["amass"].require_local() == tmp_path
    assert sources["omomo"].local_path == tmp_path / "omomo"
    with pytest.raises(HoloError, match="local copy of source 'lafan1' not found"):
        sources["lafan1"].require_local()
    (tmp_path / "broken.toml").write_text("suite = 'training'\n[[source]]\nid = 'x'\n")
    with pytest.raises(HoloError, match="source 'x' lacks name"):
        load_sources(tmp_path / "broken.toml")
