"""What `holo view` is given to draw (`holodata.view`): the clips of a run, its catalog, its database and an eval
folder with their verdicts, the human clip and its retarget targets beside the robot clip, and the score's
per-frame findings, which sum to the clip scores `holo score` gives. No browser or viser needed."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest


@pytest.fixture(scope="module")
def library():
    from holodata.core.robot import g1
    from holodata.score.scorer import Scorer
    from holodata.view.sources import Library

    spec = g1()
    return Library(spec, Scorer(spec))


def test_a_run_its_database_and_an_eval_become_clips_with_their_verdicts(demo_and_evals, walk, library):
    from holodata.core.npzio import load_npz
    from holodata.view.sources import open_paths

    run = demo_and_evals["run"]
    catalog = {r["clip_id"]: r for r in pq.read_table(run / "catalog.parquet").to_pylist()}
    for path in (run, run / "catalog.parquet", run / "db"):
        opened = open_paths([path], library)
        assert {e.name for e in opened.entries} == set(catalog)
        entry = opened.entries[opened.first[0]]
        assert (entry.decision, entry.reasons) == (catalog[entry.name]["decision"], catalog[entry.name]["reasons"])
        view = entry.load()
        # The robot clip with the human clip it came from, and the targets the IK tracked.
        assert view.robot_qpos.shape == (view.num_frames, 36) and view.skeleton is not None
        assert view.targets.pos_w.shape[0] == view.num_frames and "(as in the catalog)" in view.summary[0]
    opened = open_paths([demo_and_evals["pd-replay"]], library)
    row = pq.read_table(demo_and_evals["pd-replay"] / "clips.parquet").to_pylist()[0]
    entry = opened.entries[0]
    assert entry.decision == ("success" if row["success"] else "failure")
    view = entry.load()
    arrays = load_npz(demo_and_evals["pd-replay"] / row["rollout"])
    np.testing.assert_allclose(view.robot_qpos[:, 7:], arrays["robot_dof_pos"], atol=1e-6)
    np.testing.assert_allclose(view.ghost_qpos[:, 7:], arrays["ref_dof_pos"], atol=1e-6)
    # Files given one by one: the human clip pairs with the robot clip retargeted from it.
    opened = open_paths([*walk], library)
    assert [e.name for e in opened.entries] == [walk[0].stem]


def test_the_markers_are_what_the_score_counted(squat, library):
    """The per-frame findings come from the scorer's own pass: summed, they are its clip scores."""
    from holodata.formats.holonpz import read_holomotion_npz
    from holodata.render.viewer.overlays import frame_text
    from holodata.view.frames import scored

    motion = read_holomotion_npz(squat).replace(bodies=None)
    # Through the floor for a while (the pelvis sinks 15 cm), and the left arm into the torso for another.
    root = motion.root_pos_w.copy()
    root[20:35, 2] -= 0.15
    dof = motion.dof_pos.copy()
    dof[5:15, library.spec.joint_names.index("left_shoulder_roll_joint")] = -0.4
    motion = motion.replace(root_pos_w=root, dof_pos=dof)
    score, overlays = scored(motion, library.scorer)
    assert score.scores == pytest.approx(library.scorer.score_motion(motion).scores, nan_ok=True)
    assert overlays.penetration_m.max() == pytest.approx(score.scores["penetration_max_m"])
    floor = overlays.contact_floor
    deepest = np.zeros(motion.num_frames)
    np.maximum.at(deepest, overlays.contact_frame[floor], overlays.contact_depth_m[floor])
    np.testing.assert_allclose(deepest, overlays.penetration_m, atol=1e-12)
    assert (overlays.penetration_m > overlays.deep_m).sum() == score.scores["penetration_frames"] > 0
    assert overlays.self_collision.sum() == score.scores["self_collision_frames"]
    selfc = np.zeros(motion.num_frames, dtype=bool)
    selfc[overlays.contact_frame[~floor]] = True
    np.testing.assert_array_equal(selfc, overlays.self_collision)
    assert overlays.self_collision[5:15].all() and "torso_link" in frame_text(overlays, 10)
    legs = overlays.group_ratio()["legs"]
    assert np.isnan(legs).any() == (score.scores["leg_torque_valid_ratio"] < 1.0)


def test_a_clip_that_failed_in_the_pipeline_is_listed_and_the_next_one_is_shown(demo_and_evals, library, tmp_path):
    import shutil

    import pyarrow as pa

    from holodata.core.errors import HoloError
    from holodata.view.sources import open_paths

    run = tmp_path / "run"
    shutil.copytree(demo_and_evals["run"], run)
    rows = pq.read_table(run / "catalog.parquet").to_pylist()
    rows.append({"clip_id": "broken", "source_dataset": "x", "ok": False, "error": "import: not a motion file"})
    pq.write_table(pa.Table.from_pylist(rows), run / "catalog.parquet")
    opened = open_paths([run], library)
    worst = opened.entries[opened.first[0]]
    assert (worst.name, worst.decision, worst.reasons) == ("broken", "error", "import: not a motion file")
    with pytest.raises(HoloError, match="no robot or human motion to show"):
        worst.load()
    i, view = opened.load_first()
    assert opened.entries[i].name == rows[0]["clip_id"] and view.robot_qpos is not None
