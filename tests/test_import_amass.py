"""AMASS import: physical sense on real clips, every file variant, the exact body-model path, bad input."""

import warnings
from pathlib import Path

import numpy as np
import pytest

from holodata.core.errors import HoloError
from holodata.core.rotations import quat_apply
from holodata.formats.human import bone_lengths
from holodata.formats.smpl import (
    SMPL_PARENTS,
    TEMPLATE_OFFSETS,
    find_body_model,
    load_amass,
    load_body_model,
    read_amass,
    template_height,
    template_rest_joints,
)
from holodata.ingest.importer import import_file
from tests.conftest import SHARED_DATA, requires_shared
from tests.helpers import amass_file

AMASS = SHARED_DATA / "amass"
REAL = ["amass_smplh_female_500f.npz", "accad_a1_stand_smplh.npz",
        "accad_c17_run_change_direction_smplx_stageii.npz"]


def quiet_import(path, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return import_file(path, **kw)


def upright(m):
    """Frames whose pelvis frame has its up axis within ~25° of world +Z."""
    up = quat_apply(m.joint_quat_w[:, 0], np.array([0.0, 0.0, 1.0]))
    return up[:, 2] > 0.9


@requires_shared
@pytest.mark.parametrize("name", REAL)
def test_real_clips_make_physical_sense(name):
    m = quiet_import(AMASS / name)
    with np.load(AMASS / name, allow_pickle=False) as z:
        frames = z["trans"].shape[0]
        fps = float(z["mocap_framerate"] if "mocap_framerate" in z.files else z["mocap_frame_rate"])
    assert m.num_frames == frames and m.fps == fps
    assert m.duration_s == pytest.approx(frames / fps)
    assert len(m.joint_names) == 22 and m.metadata["body_model"] == "template"
    assert 1.4 <= m.height_m <= 2.0
    # Rigid bones: every bone keeps its length in every frame.
    bl = bone_lengths(m)
    assert np.abs(bl - bl[0]).max() < 1e-9 and bl.min() > 0.02
    ok = upright(m)
    assert ok.mean() > 0.5
    head, pelvis = m.index("head"), m.index("pelvis")
    assert np.all(m.joint_pos_w[ok, head, 2] > m.joint_pos_w[ok, pelvis, 2] + 0.3)
    # The pelvis frame's +Y points from the right hip to the left hip: the rest-frame convention holds.
    lr = m.joint_pos_w[:, m.index("left_hip")] - m.joint_pos_w[:, m.index("right_hip")]
    left = quat_apply(m.joint_quat_w[:, 0], np.array([0.0, 1.0, 0.0]))
    cos = np.sum(lr * left, axis=-1) / np.linalg.norm(lr, axis=-1)
    assert cos.min() > 0.95
    # AMASS already stands its bodies on z ≈ 0, so aligning the template skeleton moves it only a little.
    assert abs(m.metadata["ground_offset_m"]) < 0.05
    assert m.metadata["source_sha256"] and m.metadata["fps_source"].startswith("mocap_frame")


@requires_shared
def test_standing_clip_has_both_feet_on_the_floor():
    m = quiet_import(AMASS / "accad_a1_stand_smplh.npz")
    z = m.joint_pos_w[..., 2]
    for side in ("left", "right"):
        foot = np.minimum(z[:, m.index(f"{side}_ankle")], z[:, m.index(f"{side}_foot")])
        assert np.all(np.abs(foot) < 0.03), side
    assert np.all(upright(m))


@requires_shared
def test_smplx_split_keys_match_the_poses_array(tmp_path):
    src = AMASS / "accad_c17_run_change_direction_smplx_stageii.npz"
    with np.load(src, allow_pickle=False) as z:
        keep = {k: z[k] for k in ("poses", "trans", "betas", "gender", "mocap_frame_rate")}
    np.savez(tmp_path / "poses_only.npz", **keep)
    a = quiet_import(src)
    b = quiet_import(tmp_path / "poses_only.npz")
    np.testing.assert_allclose(a.joint_pos_w, b.joint_pos_w, atol=1e-9)
    assert a.metadata["model_type"] == b.metadata["model_type"] == "smplx"


@requires_shared
def test_trim_and_resample_on_a_real_clip():
    m = quiet_import(AMASS / "amass_smplh_female_500f.npz", fps=50.0, start=1.0, end=3.0)
    assert m.fps == 50.0 and m.num_frames == 100
    assert m.metadata["fps_source"] == "mocap_framerate" and m.metadata["resampled_from_fps"] == 120.0
    assert [s["step"] for s in m.metadata["processing"]] == ["trim", "resample", "align_ground"]


# --- synthetic variants -----------------------------------------------------------------------------------


@pytest.mark.parametrize("width, model", [(72, "smpl"), (156, "smplh"), (165, "smplx")])
def test_every_pose_width_reads_its_22_body_joints(tmp_path, width, model):
    clip = read_amass(amass_file(tmp_path / "a.npz", width=width))
    assert clip.model_type == model and clip.body_pose.shape == (30, 22, 3)


def test_variants_of_rate_gender_and_betas(tmp_path):
    p = amass_file(tmp_path / "a.npz", mocap_framerate=None, mocap_frame_rate=np.array(30.0),
                   gender=np.array(b"male"), betas=np.zeros(10))
    clip = read_amass(p)
    assert (clip.fps, clip.fps_source, clip.gender, len(clip.betas)) == (30.0, "mocap_frame_rate", "male", 10)
    assert read_amass(p, source_fps=24.0).fps == 24.0


def test_split_keys_without_poses(tmp_path):
    T = 12
    p = amass_file(tmp_path / "a.npz", T=T, width=165, poses=None, root_orient=np.zeros((T, 3)),
                   pose_body=np.zeros((T, 63)), pose_jaw=np.zeros((T, 3)))
    clip = read_amass(p)
    assert clip.model_type == "smplx" and clip.body_pose.shape == (T, 22, 3)


def test_rest_pose_matches_the_template_offsets(tmp_path):
    T = 3
    p = amass_file(tmp_path / "a.npz", T=T, poses=np.zeros((T, 156)), trans=np.zeros((T, 3)),
                   betas=np.zeros(16))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = load_amass(p)
    rest = template_rest_joints(template_height(np.zeros(16)))
    # Zero pose: the model-frame rest skeleton, unrotated (the body lies along world +Y).
    np.testing.assert_allclose(m.joint_pos_w[0], rest, atol=1e-12)
    np.testing.assert_allclose(rest[1] - rest[0], TEMPLATE_OFFSETS[1], atol=1e-12)


def test_template_height_follows_betas_and_is_warned(tmp_path):
    with pytest.warns(UserWarning, match="template"):
        tall = load_amass(amass_file(tmp_path / "tall.npz", betas=np.r_[2.0, np.zeros(15)]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        short = load_amass(amass_file(tmp_path / "short.npz", betas=np.r_[-2.0, np.zeros(15)]))
    assert tall.height_m == pytest.approx(1.86) and short.height_m == pytest.approx(1.46)
    ratio = bone_lengths(tall)[0] / bone_lengths(short)[0]
    np.testing.assert_allclose(ratio, 1.86 / 1.46, rtol=1e-9)


# --- exact path: a synthetic body model in the real file layout ------------------------------------------


def body_model_dir(root: Path, model="smplh", gender="female", n_betas=16, seed=0) -> Path:
    """A fake SMPL-H model file with the real keys, dtypes and shapes (V vertices, 52 joints)."""
    rng = np.random.default_rng(seed)
    J, per = 52, 4
    V = J * per
    rest = np.concatenate([template_rest_joints(1.66), rng.normal(scale=0.05, size=(J - 22, 3))])
    v_template = np.repeat(rest, per, axis=0) + rng.normal(scale=0.01, size=(V, 3))
    j_regressor = np.zeros((J, V))
    for j in range(J):
        j_regressor[j, j * per:(j + 1) * per] = 1.0 / per
    kintree = np.zeros((2, J), dtype=np.int64)
    kintree[0, :22] = SMPL_PARENTS
    kintree[0, 22:] = 20
    kintree[0, 0] = 4294967295
    kintree[1] = np.arange(J)
    folder = root / model / gender
    folder.mkdir(parents=True)
    np.savez(folder / "model.npz", J_regressor=j_regressor, v_template=v_template,
             shapedirs=rng.normal(scale=0.02, size=(V, 3, n_betas)), kintree_table=kintree,
             weights=np.full((V, J), 1.0 / J), posedirs=np.zeros((V, 3, 459)), f=np.zeros((10, 3), np.uint32))
    return root


def test_exact_path_uses_the_model_and_betas_move_the_joints(tmp_path):
    models = body_model_dir(tmp_path / "models")
    T = 4
    zero = amass_file(tmp_path / "zero.npz", T=T, betas=np.zeros(16))
    shaped = amass_file(tmp_path / "shaped.npz", T=T, betas=np.r_[3.0, -2.0, np.zeros(14)])
    a = import_file(zero, body_model=models, ground=False)
    b = import_file(shaped, body_model=models, ground=False)
    assert a.metadata["body_model"] == b.metadata["body_model"] == "exact"
    model = load_body_model(find_body_model(models, "smplh", "female"))
    for m, src, betas in ((a, zero, np.zeros(16)), (b, shaped, np.r_[3.0, -2.0, np.zeros(14)])):
        rest = model.rest_joints(betas)
        with np.load(src, allow_pickle=False) as z:
            trans = z["trans"]
        # The posed pelvis is trans + J₀ of this body's shape, and bones keep the shaped rest lengths.
        np.testing.assert_allclose(m.joint_pos_w[:, 0], trans + rest[0], atol=1e-9)
        want = np.linalg.norm(rest[1:] - rest[SMPL_PARENTS[1:]], axis=-1)
        np.testing.assert_allclose(bone_lengths(m), np.broadcast_to(want, (T, 21)), atol=1e-9)
        assert m.height_m == pytest.approx(model.height(betas))
    assert np.abs(bone_lengths(a) - bone_lengths(b)).max() > 0.01


def test_body_model_lookup_falls_back_to_neutral_and_refuses_pickles(tmp_path):
    models = body_model_dir(tmp_path / "models", gender="neutral")
    assert find_body_model(models, "smplh", "male").parts[-2] == "neutral"
    with pytest.raises(HoloError, match="no smplx body model"):
        find_body_model(models, "smplx", "female")
    pkl = tmp_path / "SMPL_NEUTRAL.pkl"
    pkl.write_bytes(b"\x80\x04N.")
    with pytest.raises(HoloError, match="pickle"):
        load_body_model(pkl)
    bad = tmp_path / "bad" / "smplh" / "female"
    bad.mkdir(parents=True)
    np.savez(bad / "model.npz", v_template=np.zeros((3, 3)))
    with pytest.raises(HoloError, match="lacks 'J_regressor'"):
        load_body_model(bad / "model.npz")


def test_trusted_pickle_model_in_smpl_naming(tmp_path):
    import pickle

    src = body_model_dir(tmp_path / "npz")
    with np.load(src / "smplh" / "female" / "model.npz", allow_pickle=False) as z:
        parts = {k: z[k] for k in ("J_regressor", "v_template", "shapedirs", "kintree_table")}
    pkl_dir = tmp_path / "pkl"
    pkl_dir.mkdir()
    with open(pkl_dir / "basicmodel_f_lbs_10_207_0_v1.1.0.pkl", "wb") as f:
        pickle.dump(parts, f)
    with pytest.raises(HoloError, match="no smpl body model"):
        find_body_model(pkl_dir, "smpl", "female")
    found = find_body_model(pkl_dir, "smpl", "female", trust_pickle=True)
    a = load_body_model(found, trust_pickle=True)
    b = load_body_model(src / "smplh" / "female" / "model.npz")
    np.testing.assert_array_equal(a.rest_joints(np.ones(16)), b.rest_joints(np.ones(16)))


# --- bad input --------------------------------------------------------------------------------------------


def bad_file(tmp_path: Path, how: str) -> Path:
    p = tmp_path / f"{how.replace(' ', '_')}.npz"
    if how == "truncated":
        p.write_bytes(amass_file(tmp_path / "good.npz").read_bytes()[:700])
    elif how == "not a zip":
        p.write_text("poses trans\n1 2 3\n")
    elif how == "missing poses":
        amass_file(p, poses=None)
    elif how == "missing trans":
        amass_file(p, trans=None)
    elif how == "mismatched lengths":
        amass_file(p, trans=np.zeros((29, 3)))
    elif how == "NaN":
        poses = np.zeros((30, 156))
        poses[11, 40] = np.nan
        amass_file(p, poses=poses)
    elif how == "unknown width":
        amass_file(p, width=99)
    elif how == "fps zero":
        amass_file(p, mocap_framerate=np.array(0.0))
    elif how == "fps negative":
        amass_file(p, mocap_framerate=np.array(-120.0))
    elif how == "no fps":
        amass_file(p, mocap_framerate=None)
    elif how == "pickled gender":
        amass_file(p, gender=np.array(["female"], dtype=object))
    elif how == "zero frames":
        amass_file(p, poses=np.zeros((0, 156)), trans=np.zeros((0, 3)))
    return p


BAD = [("truncated", "not an NPZ"), ("not a zip", "not an NPZ"), ("missing poses", "missing 'poses'"),
       ("missing trans", "missing 'trans'"), ("mismatched lengths", "30 frames but 'trans' has 29"),
       ("NaN", "NaN or inf (first at frame 11)"), ("unknown width", "unknown pose width 99"),
       ("fps zero", "must be > 0"), ("fps negative", "must be > 0"), ("no fps", "no frame rate"),
       ("pickled gender", "pickled"), ("zero frames", "zero frames")]


@pytest.mark.parametrize("how, words", BAD)
def test_bad_amass_files_get_one_line_errors(tmp_path, how, words):
    with pytest.raises(HoloError) as e:
        quiet_import(bad_file(tmp_path, how))
    msg = str(e.value)
    assert words in msg and "\n" not in msg and msg.startswith(str(tmp_path))
