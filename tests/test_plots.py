"""Score histograms and eval bar charts a person can read: bins from the data, one labelled point per clip
when there are few, units on the axes, whole-number counts, and a real axis for values that are all equal."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(autouse=True)
def close_figures():
    yield
    import matplotlib.pyplot as plt

    plt.close("all")


def whole(ticks) -> bool:
    return all(float(t).is_integer() for t in ticks)


def test_many_distinct_values_get_bins_from_the_data_and_whole_number_counts():
    from holodata.render.plots import histogram

    values = np.random.default_rng(0).gamma(3.0, 100.0, size=80)
    fig = histogram(values, [f"clip{i}" for i in range(80)], "jerk_max", "m/s³", [("warn", 2000.0)])
    ax = fig.axes[0]
    assert len(ax.patches) > 5  # five fixed bins merged clips that differ by a factor of two
    assert sum(p.get_height() for p in ax.patches) == 80
    assert whole(ax.get_yticks()) and ax.get_ylabel() == "clips"
    assert ax.get_xlabel() == "jerk_max (m/s³)"
    assert "warn 2000 (off scale)" in [t.get_text() for t in ax.get_legend().get_texts()]


def test_a_few_clips_are_one_labelled_point_each():
    from holodata.render.plots import histogram

    fig = histogram([0.3, float("nan"), 0.1, 0.2], ["b", "broken", "c", "a"], "skate_ratio",
                    "share of foot-frames")
    ax = fig.axes[0]
    assert len(ax.collections[0].get_offsets()) == 3  # NaN (a clip without this score) is left out
    assert [t.get_text() for t in ax.get_yticklabels()] == ["c", "a", "b"]  # sorted by value
    assert ax.get_xlabel() == "skate_ratio (share of foot-frames)"


def test_equal_values_get_an_axis_that_reaches_the_thresholds_and_counts_get_whole_ticks():
    from holodata.render.plots import histogram

    fig = histogram([0.0] * 40, [f"c{i}" for i in range(40)], "torque_exceed_arms", "share of frames",
                    [("warn", 0.02), ("reject", 0.1)])
    ax = fig.axes[0]
    lo, hi = ax.get_xlim()
    assert lo < 0.0 < 0.1 < hi < 0.2  # not a ±1 axis around the one value, nor an empty one
    [bar] = ax.patches
    assert bar.get_height() == 40 and bar.get_width() < (hi - lo) / 10
    frames = histogram([0.0] * 30 + [13.0, 31.0], [f"c{i}" for i in range(32)], "penetration_frames", "frames")
    assert whole(frames.axes[0].get_xticks()) and whole(frames.axes[0].get_yticks())


def test_a_bar_chart_of_an_all_zero_metric_has_a_readable_axis():
    from holodata.render.plots import bar_chart

    colours = ["tab:blue", "tab:blue", "tab:orange"]
    ax = bar_chart(["walk", "run", "macro"], [0.0, 0.0, float("nan")], colours, "kinematic: MPKPE (mm)",
                   "MPKPE (mm)").axes[0]
    assert ax.get_ylim() == (0.0, 1.0)  # not an empty ±0.04 axis
    assert [t.get_text() for t in ax.texts] == ["0", "0", "n/a"]



def test_long_clip_names_stay_inside_the_figure_and_keep_their_ends():
    from holodata.render.plots import histogram

    names = ["amass__accad_c17_run_change_direction_smplx_stageii", "g1_csv__walk1_subject1"]
    fig = histogram([0.2, 0.4], names, "skate_ratio", "share of foot-frames")
    fig.canvas.draw()
    labels = fig.axes[0].get_yticklabels()
    box = fig.bbox
    assert all(t.get_window_extent().x0 >= box.x0 for t in labels)
    texts = [t.get_text() for t in labels]
    assert "g1_csv__walk1_subject1" in texts
    long = next(t for t in texts if t.startswith("amass__"))
    assert long.endswith("stageii") and "…" in long
