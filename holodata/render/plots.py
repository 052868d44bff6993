"""PNG plots of per-clip numbers that a person can read at a glance (score histograms, eval bar charts).

Few clips are drawn one point per clip, labelled, since a histogram of a handful of values merges them into
anonymous bars; more get a histogram whose bins come from the data (numpy's "auto" rule). Axes carry units,
counts are whole numbers, and a set of equal values (all zero, say) still gets a readable axis around them.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from holodata.core.files import atomic_write

STRIP_MAX = 12  # up to this many clips, each one is a labelled point
_WARN, _REJECT = "#dd8452", "#c44e52"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


LABEL_MAX = 32  # characters of a clip's name on an axis; a longer one keeps its start and end


def short_label(name: str, width: int = LABEL_MAX) -> str:
    """`name` cut in the middle to `width` characters, so that a long clip name cannot push a plot off its figure."""
    if len(name) <= width:
        return name
    head = (width - 1) // 2
    return f"{name[:head]}…{name[len(name) - (width - 1 - head):]}"


def _span(lo: float, hi: float, marks: Sequence[float] = ()) -> tuple[float, float]:
    """Axis limits around data in [lo, hi], with a margin. Equal values are shown from 0 to past them, or,
    when all are 0, to past the `marks` (thresholds) or to 1: scores are mostly non-negative, and the
    thresholds are then the only scale there is."""
    if hi == lo == 0.0:
        hi = 1.1 * max([m for m in marks if m > 0], default=1.0 / 1.1)
    elif hi == lo:
        lo, hi = min(0.0, 2.0 * lo), max(0.0, 2.0 * hi)
    pad = 0.05 * (hi - lo)
    return lo - pad, hi + pad


def _bins(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Histogram bin edges from the data (numpy's "auto"), whole-number wide and centred on whole numbers
    for counts such as frames; one narrow bin when every value is the same."""
    if x.max() == x.min():
        return x[0] + np.array([-1.0, 1.0]) * (hi - lo) / 60
    edges = np.histogram_bin_edges(x, bins="auto")
    if np.all(x == np.round(x)):
        width = max(1.0, float(np.round(edges[1] - edges[0])))
        edges = np.arange(x.min() - 0.5 * width, x.max() + width, width)
    return edges


def png_bytes(fig) -> bytes:
    """`fig` as PNG bytes; the figure is released."""
    buf = io.BytesIO()
    try:
        fig.savefig(buf, dpi=90, format="png")
    finally:
        _pyplot().close(fig)
    return buf.getvalue()


def image_png(image: np.ndarray) -> bytes:
    """An RGB image (H, W, 3) uint8 as PNG bytes."""
    from matplotlib.image import imsave

    buf = io.BytesIO()
    imsave(buf, image, format="png")
    return buf.getvalue()


def save_png(fig, path: str | os.PathLike) -> Path:
    """Write `fig` as a PNG, atomically, and release it."""
    data = png_bytes(fig)
    path = Path(path)
    with atomic_write(path) as tmp:
        tmp.write_bytes(data)
    return path


def histogram(values: Sequence[float], names: Sequence[str], title: str, unit: str,
              thresholds: Sequence[tuple[str, float]] = ()):
    """A figure of the finite `values` (one per clip, named by `names`) with `thresholds` (label, value)
    drawn as dashed lines; a threshold off the data's scale is listed in the legend only."""
    from matplotlib.ticker import MaxNLocator

    plt = _pyplot()
    pairs = [(v, n) for v, n in zip(values, names, strict=True) if math.isfinite(v)]
    x = np.array([v for v, _ in pairs])
    lo, hi = _span(float(x.min()), float(x.max()), [value for _, value in thresholds])
    strip = len(x) <= STRIP_MAX
    fig, ax = plt.subplots(figsize=(5.5, max(2.4, 1.2 + 0.28 * len(x)) if strip else 3.2))
    if strip:
        order = np.argsort(x, kind="stable")
        ax.scatter(x[order], np.arange(len(x)), color="#4c72b0", zorder=3)
        ax.set_yticks(np.arange(len(x)), [short_label(pairs[i][1]) for i in order], fontsize=7)
        ax.set_ylim(-0.7, len(x) - 0.3)
        ax.grid(axis="x", alpha=0.3)
    else:
        edges = _bins(x, lo, hi)
        ax.hist(x, bins=edges, color="#4c72b0", edgecolor="white")
        lo, hi = min(lo, edges[0]), max(hi, edges[-1])
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_ylabel("clips")
    for (label, value), colour in zip(thresholds, (_WARN, _REJECT), strict=False):
        if lo <= value <= hi:
            ax.axvline(value, color=colour, linestyle="--", label=f"{label} {value:g}")
        else:
            ax.plot([], [], color=colour, linestyle="--", label=f"{label} {value:g} (off scale)")
    if thresholds:
        ax.legend(fontsize=7)
    if np.all(x == np.round(x)):  # counts (frames): no half-frame ticks
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlim(lo, hi)
    ax.set_xlabel(f"{title} ({unit})" if unit else title)
    ax.set_title(f"{title}: {len(x)} clip{'s' if len(x) != 1 else ''}", fontsize=10)
    fig.tight_layout()
    return fig


def bar_chart(labels: Sequence[str], values: Sequence[float], colours: Sequence[str], title: str, ylabel: str):
    """A figure with a labelled bar per value (NaN drawn as an empty "n/a"); the value axis starts at 0 and
    reaches past the largest value, or to 1 when every value is 0 or NaN."""
    plt = _pyplot()
    finite = [v for v in values if math.isfinite(v)]
    top = max(finite, default=0.0)
    bottom = min(0.0, min(finite, default=0.0))
    fig, ax = plt.subplots(figsize=(max(4.0, 0.9 * len(labels) + 2.0), 3.2))
    bars = ax.bar(labels, [v if math.isfinite(v) else 0.0 for v in values], color=colours)
    ax.bar_label(bars, labels=[f"{v:.4g}" if math.isfinite(v) else "n/a" for v in values], fontsize=8)
    ax.set_ylim(1.15 * bottom, 1.15 * top if top > 0 else 1.0)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.tick_params(axis="x", labelrotation=30)
    fig.tight_layout()
    return fig
