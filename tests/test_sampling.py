"""Failure-adaptive start sampling: bins, the failure average, the look-back kernel and the uniform share."""

from __future__ import annotations

import numpy as np
import pytest

from holotrain.env.config import SamplingConfig
from holotrain.env.sampling import AdaptiveSampler


class IndexSource:
    """A source whose windows are just their (clip, start) pairs: uniform over start frames."""

    def __init__(self, lengths):
        self.clip_lengths = np.asarray(lengths)

    def sample_windows(self, num, length, rng):
        span = np.maximum(self.clip_lengths - length + 1, 1)
        clip = rng.choice(len(span), size=num, p=span / span.sum())
        return self.windows(clip, (rng.random(num) * span[clip]).astype(np.int64), length)

    def windows(self, clip_index, start, length):
        assert np.all(np.asarray(start) + length <= self.clip_lengths[clip_index])
        return {"clip_index": np.asarray(clip_index), "start": np.asarray(start)}


def make(lengths=(600, 300), window=101, **cfg):
    return AdaptiveSampler(IndexSource(lengths), np.asarray(lengths), window, fps=50.0,
                           cfg=SamplingConfig(adaptive=True, **cfg))


def test_bins_cover_every_start_frame_of_every_clip():
    s = make()
    # 500 and 200 start frames in 50-frame (1 s) bins.
    assert s.num_bins == 10 + 4 and s.first_bin.tolist() == [0, 10]
    assert s._bin(np.array([0, 0, 1, 1]), np.array([0, 499, 0, 10_000])).tolist() == [0, 9, 10, 13]


def test_without_failures_the_source_samples():
    s = make()
    a = s.sample_windows(64, 101, np.random.default_rng(3))
    b = s.source.sample_windows(64, 101, np.random.default_rng(3))
    np.testing.assert_array_equal(a["start"], b["start"])


def test_starts_follow_failures_and_a_little_before_them():
    s = make(ema=0.5, uniform_share=0.0, kernel_bins=3, kernel_decay=0.5)
    for _ in range(20):  # everybody fails at frame 320 of clip 0 (bin 6)
        s.record(np.zeros(8, dtype=np.int64), np.full(8, 320), np.ones(8, dtype=bool))
    p = s.start_probabilities()
    assert p[6] > p[5] > p[4] > 0 and p[:4].sum() == 0 and p[7:].sum() == 0
    np.testing.assert_allclose(p[[6, 5, 4]], np.array([1, 0.5, 0.25]) / 1.75)
    w = s.sample_windows(2000, 101, np.random.default_rng(0))
    assert np.all(w["clip_index"] == 0) and np.all((w["start"] >= 200) & (w["start"] < 350))


def test_the_kernel_stays_inside_its_clip():
    s = make(ema=1.0, uniform_share=0.0)
    s.record(np.array([1]), np.array([0]), np.array([True]))  # the first bin of clip 1
    p = s.start_probabilities()
    assert p[10] == 1.0 and p[9] == 0.0  # clip 0's last bin gets nothing from clip 1's failures


def test_the_average_forgets_and_the_uniform_share_stays():
    s = make(ema=0.1, uniform_share=0.5)
    s.record(np.array([0]), np.array([0]), np.array([True]))
    before = s.failures[0]
    for _ in range(50):
        s.record(np.array([0]), np.array([0]), np.array([False]))
    assert s.failures[0] == pytest.approx(before * 0.9**50)
    w = s.sample_windows(4000, 101, np.random.default_rng(1))
    # Half the starts come from the source (spread over both clips), half from bin 0.
    assert 0.4 < np.mean(w["start"][w["clip_index"] == 0] < 50) < 0.7 and np.any(w["clip_index"] == 1)


def test_state_round_trip_and_mismatch():
    s = make(ema=0.3)
    s.record(np.array([0, 1]), np.array([100, 50]), np.array([True, True]))
    t = make(ema=0.3)
    t.load_state_dict(s.state_dict())
    np.testing.assert_array_equal(t.failures, s.failures)
    with pytest.raises(ValueError, match="bins"):
        make(lengths=(600,)).load_state_dict(s.state_dict())
