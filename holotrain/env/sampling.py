"""Failure-adaptive choice of where training episodes start.

HoloMotion samples clips by completion rate, BeyondMimic bins one clip's timeline and draws starts from a
smoothed failure count per bin, ProtoMotions reweights motions by failure; all keep a uniform share so that
solved parts are not forgotten. `AdaptiveSampler` does BeyondMimic's binning over every clip of a source at
once, so it covers both "which clip" and "where in it".

Bins: clip c's possible start frames 0 … span_c − 1 (span_c = length_c − window + 1, at least 1) are cut into
bins of `bin_frames`; all clips' bins sit end to end in one array. A failure at frame f of clip c counts for
the bin holding min(f, span_c − 1).
"""

from __future__ import annotations

import numpy as np

from holotrain.env.config import SamplingConfig


class AdaptiveSampler:
    """Draws (clip, start) pairs for windows of `window` frames; `record` feeds it the failures.

    `source` must have `sample_windows(num, length, rng)` (the uniform share) and `windows(clip_index, start,
    length)`; `clip_lengths` (num_clips,) are its clips' frame counts.
    """

    def __init__(self, source, clip_lengths: np.ndarray, window: int, fps: float, cfg: SamplingConfig):
        self.source, self.cfg, self.window = source, cfg, window
        self.bin_frames = max(1, round(cfg.bin_s * fps))
        self.span = np.maximum(np.asarray(clip_lengths, dtype=np.int64) - window + 1, 1)  # (C,)
        bins = -(-self.span // self.bin_frames)  # ceil
        self.first_bin = np.concatenate([[0], np.cumsum(bins)[:-1]])  # (C,) index of each clip's first bin
        self.bin_clip = np.repeat(np.arange(len(bins)), bins)  # (num_bins,) clip of each bin
        self.failures = np.zeros(int(bins.sum()))  # EMA of failures per bin and control step

    @property
    def num_bins(self) -> int:
        return len(self.failures)

    def record(self, clip_index: np.ndarray, frame: np.ndarray, failed: np.ndarray) -> None:
        """One control step of all environments: clip_index, frame (N,) where each environment is (frame within
        its clip), failed (N,) bool. Every step decays the average, so a bin nobody fails in fades out."""
        counts = np.zeros_like(self.failures)
        if failed.any():
            c = clip_index[failed]
            np.add.at(counts, self._bin(c, frame[failed]), 1.0)
        self.failures += self.cfg.ema * (counts - self.failures)

    def _bin(self, clip: np.ndarray, frame: np.ndarray) -> np.ndarray:
        f = np.clip(frame, 0, self.span[clip] - 1)
        return self.first_bin[clip] + f // self.bin_frames

    def start_probabilities(self) -> np.ndarray:
        """(num_bins,) P(start bin) of the adaptive part: failures spread back over the `kernel_bins` bins before
        them (within the same clip), normalised; all zeros before any failure was seen."""
        cfg = self.cfg
        w = self.failures.copy()
        for k in range(1, cfg.kernel_bins):
            ahead = np.zeros_like(w)
            ahead[:-k] = self.failures[k:]
            same_clip = np.zeros(len(w), dtype=bool)
            same_clip[:-k] = self.bin_clip[:-k] == self.bin_clip[k:]
            w += cfg.kernel_decay**k * np.where(same_clip, ahead, 0.0)
        total = w.sum()
        return w / total if total > 0 else w

    def sample_windows(self, num: int, length: int, rng: np.random.Generator) -> dict:
        """`num` windows of `length` (= the `window` this sampler was built for) frames."""
        p = self.start_probabilities()
        if p.sum() == 0:
            return self.source.sample_windows(num, length, rng)
        adaptive = rng.random(num) >= self.cfg.uniform_share
        if not adaptive.any():
            return self.source.sample_windows(num, length, rng)
        bins = rng.choice(self.num_bins, size=int(adaptive.sum()), p=p)
        clip = self.bin_clip[bins]
        offset = (bins - self.first_bin[clip]) * self.bin_frames
        width = np.minimum(self.bin_frames, self.span[clip] - offset)
        start = offset + (rng.random(len(bins)) * width).astype(np.int64)
        chosen = self.source.windows(clip, start, length)
        rest = ~adaptive
        if not rest.any():
            return chosen
        return _interleave(adaptive, chosen, self.source.sample_windows(int(rest.sum()), length, rng))

    def windows(self, clip_index: np.ndarray, start: np.ndarray, length: int) -> dict:
        return self.source.windows(clip_index, start, length)

    def state_dict(self) -> dict:
        return {"failures": self.failures.copy()}

    def load_state_dict(self, state: dict) -> None:
        if state["failures"].shape != self.failures.shape:
            raise ValueError(f"sampler state has {state['failures'].shape[0]} bins, this source {self.num_bins}")
        self.failures[...] = state["failures"]


def _interleave(first: np.ndarray, a: dict, b: dict) -> dict:
    """One batch of windows from two: row i is the next of `a` where `first[i]`, else the next of `b`.
    Per-window arrays are (n, ...); anything else (the frame rate) is shared and taken from `a`."""
    out = {}
    for k, va in a.items():
        if isinstance(va, np.ndarray) and va.ndim and va.shape[0] == first.sum():
            rows = np.empty((len(first), *va.shape[1:]), dtype=va.dtype)
            rows[first], rows[~first] = va, b[k]
            out[k] = rows
        else:
            out[k] = va
    return out
