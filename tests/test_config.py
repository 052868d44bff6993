"""The one config loader: nested frozen dataclasses from TOML tables, unknown keys refused by dotted path."""

from dataclasses import dataclass, field

import pytest

from holodata.core.config import dataclass_from_dict
from holodata.core.errors import HoloError
from holodata.pipeline import load_pipeline
from holodata.retarget.config import config_path_for, load_config
from holodata.score.scorer import ScoreConfig


@dataclass(frozen=True)
class Gains:
    kp: float = 1.0
    limits: tuple[float, float] = (0.0, 1.0)


@dataclass(frozen=True)
class Joint:
    name: str
    gains: Gains = field(default_factory=Gains)


@dataclass(frozen=True)
class Robot:
    joints: tuple[Joint, ...] = ()
    gains: Gains = field(default_factory=Gains)
    groups: dict[str, tuple[str, ...]] = field(default_factory=dict)
    enabled: bool = True
    steps: int = 10
    note: str | None = None


def test_tables_fill_nested_dataclasses_lists_fill_tuples_and_defaults_stay():
    robot = dataclass_from_dict(Robot, {"joints": [{"name": "knee", "gains": {"kp": 5}}, {"name": "hip"}],
                                        "gains": {"limits": [-1, 2.5]}, "groups": {"legs": ["knee", "hip"]}})
    assert robot == Robot(joints=(Joint("knee", Gains(kp=5)), Joint("hip")), gains=Gains(limits=(-1, 2.5)),
                          groups={"legs": ("knee", "hip")})


def test_a_base_supplies_what_the_table_leaves_out_at_every_depth():
    base = Robot(gains=Gains(kp=3.0, limits=(0.0, 9.0)), steps=4)
    assert dataclass_from_dict(Robot, {"gains": {"kp": 7.0}}, base=base) == Robot(gains=Gains(7.0, (0.0, 9.0)), steps=4)


@pytest.mark.parametrize("data, problem", [
    ({"gains": {"kpp": 1.0}}, "robot.toml: unknown config key 'gains.kpp'"),
    ({"joints": [{"name": "a"}, {"name": "b", "gain": {}}]}, "robot.toml: unknown config key 'joints[1].gain'"),
    ({"joints": [{"gains": {}}]}, "robot.toml: missing config key 'joints[0].name'"),
    ({"gains": {"limits": [1.0]}}, "robot.toml: gains.limits must be a list of 2, got [1.0]"),
    ({"gains": {"kp": "high"}}, "robot.toml: gains.kp must be a number, got 'high'"),
    ({"steps": 2.5}, "robot.toml: steps must be a whole number, got 2.5"),
    ({"enabled": 1}, "robot.toml: enabled must be true or false, got 1"),
    ({"gains": 3}, "robot.toml: gains must be a table, got 3"),
    ({"groups": {"legs": "knee"}}, "robot.toml: groups.legs must be a list, got 'knee'"),
])
def test_a_bad_key_or_value_is_one_error_naming_its_dotted_path(data, problem):
    with pytest.raises(HoloError) as e:
        dataclass_from_dict(Robot, data, path="robot.toml")
    assert str(e.value).startswith(problem)


def test_every_config_file_refuses_an_unknown_key_by_its_dotted_path(tmp_path):
    mapping = tmp_path / "map.toml"
    mapping.write_text(config_path_for("smpl").read_text().replace("[ik]\n", "[ik]\ndampin = 2\n"))
    with pytest.raises(HoloError, match="unknown config key 'ik.dampin'"):
        load_config(mapping)
    mapping.write_text(config_path_for("smpl").read_text().replace("[contact]\n", "[contact]\njoints = []\n"))
    with pytest.raises(HoloError, match="unknown config key 'contact.joints'"):  # the file names each side
        load_config(mapping)
    pipeline = tmp_path / "run.toml"
    pipeline.write_text('[[sources]]\nname = "a"\npaths = "."\nlicense = "MIT"\n')
    with pytest.raises(HoloError, match=r"unknown config key 'sources\[0\].license'"):
        load_pipeline(pipeline)
    score = tmp_path / "score.toml"
    score.write_text("jerk_maxx = [1, 2]\n")
    with pytest.raises(HoloError, match="unknown config key 'jerk_maxx'"):
        ScoreConfig.from_toml(score)
    score.write_text("jerk_max = [3000, 1500]\n")  # the config's own check names the file too
    with pytest.raises(HoloError, match=f"^{score}: jerk_max must be \\[warn, reject\\] with warn ≤ reject"):
        ScoreConfig.from_toml(score)
