"""`holo report`: one self-contained HTML page about a run and its evaluations, checked as written and as
headless Chromium shows it (no broken image, nothing from the network, the run's numbers in its tables)."""

from __future__ import annotations

import base64
import html.parser
import json
import subprocess
import tempfile
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from holodata.report.html import fmt
from tests.browser import CHROMIUM, requires_chromium
from tests.conftest import run_holo

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class _Page(html.parser.HTMLParser):
    """Every tag's attributes, and the text of each table cell, row by row."""

    def __init__(self):
        super().__init__()
        self.tags: list[tuple[str, dict]] = []
        self.rows: list[list[str]] = []
        self._cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        if tag == "tr":
            self.rows.append([])
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.rows[-1].append("".join(self._cell).strip())
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def parse(text: str) -> _Page:
    page = _Page()
    page.feed(text)
    return page


@pytest.fixture(scope="module")
def folders(demo_and_evals) -> dict[str, Path]:
    return demo_and_evals


def report(folders: dict[str, Path], out: Path, *extra) -> str:
    done = run_holo("report", *folders.values(), "--out", out, "--thumbnails", "1", "--frames", "2", *extra)
    assert done.returncode == 0, done.stderr
    return out.read_text()


def _numbers_in_tables(page: _Page, folders: dict[str, Path]) -> None:
    """The page's tables hold the catalog's clips and scores and each eval folder's four metrics."""
    rows = [tuple(r) for r in page.rows]
    catalog = pq.read_table(folders["run"] / "catalog.parquet").to_pylist()
    for clip in catalog:
        assert any(r[0] == clip["clip_id"] and fmt(clip["score"]) in r for r in rows), clip["clip_id"]
    hours = sum(c["duration_s"] for c in catalog) / 3600
    assert ("all", str(len(catalog)), fmt(round(hours, 4))) == next(r for r in rows if r[0] == "all")[:3]
    for policy in ("kinematic", "pd-replay"):
        d = pq.read_table(folders[policy] / "datasets.parquet").to_pylist()[0]
        cells = [policy, str(d["clips"]), *(fmt(d[k]) for k in
                                            ("mpkpe_mm", "mpjpe_rad", "root_vel_err_mm_per_frame", "success_rate_pct"))]
        assert tuple(cells) in rows, (cells, [r for r in rows if r[:1] == (policy,)])


def _self_contained(page: _Page) -> None:
    """Every image and video is an embedded file that decodes; nothing else is referenced."""
    images = [a for t, a in page.tags if t == "img"]
    assert images
    for a in images:
        head, data = a["src"].split(",", 1)
        assert head == "data:image/png;base64" and base64.b64decode(data).startswith(PNG_MAGIC)
    for tag, attrs in page.tags:
        for name in ("src", "href", "srcset", "poster", "action", "data"):
            assert name not in attrs or attrs[name].startswith(("data:", "#")), (tag, name, attrs[name][:80])
        assert tag not in ("script", "link", "iframe", "object", "embed"), tag


def test_the_report_holds_the_runs_numbers_and_embeds_everything(folders, tmp_path):
    text = report(folders, tmp_path / "report.html")
    page = parse(text)
    _numbers_in_tables(page, folders)
    _self_contained(page)
    assert "http://" not in text and "https://" not in text
    # One clip drawn as two frames; a video per evaluated clip, as MP4, embedded.
    assert sum(1 for t, a in page.tags if t == "img" and a.get("width") == "210") == 2
    videos = [a["src"] for t, a in page.tags if t == "video"]
    assert len(videos) == 2 and all(v.startswith("data:video/mp4;base64,") for v in videos)
    # Same input, same bytes.
    assert report(folders, tmp_path / "again.html") == text


def test_a_folder_that_is_neither_a_run_nor_an_eval_is_one_line(tmp_path):
    (tmp_path / "empty").mkdir()
    for bad, problem in ((tmp_path / "empty", "neither a holo run folder"), (tmp_path / "nope", "not a folder")):
        done = run_holo("report", bad, "--out", tmp_path / "r.html")
        assert done.returncode != 0
        assert done.stderr.strip().count("\n") == 0 and problem in done.stderr and str(bad) in done.stderr
    assert not (tmp_path / "r.html").exists()
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "catalog.parquet").write_text("not parquet")
    done = run_holo("report", tmp_path / "broken", "--out", tmp_path / "r.html")
    assert done.returncode != 0 and done.stderr.strip().count("\n") == 0 and "catalog.parquet" in done.stderr


# Run in the page after it loads: the images the browser could not decode, and every URL it was asked for.
_PROBE = """<script>
addEventListener("load", () => {
  const broken = [...document.images].filter(i => !i.complete || i.naturalWidth === 0).map(i => i.alt);
  const urls = performance.getEntriesByType("resource").map(e => e.name);
  const videos = [...document.querySelectorAll("video")];
  // Each video decodes: its metadata loads and it lasts what the eval rendered.
  const duration = v => new Promise(done => {
    v.onloadedmetadata = () => done(v.duration);
    v.onerror = () => done(-1);
  });
  Promise.all(videos.map(v => v.readyState >= 1 ? v.duration : duration(v)))
    .then(durations => document.body.setAttribute("data-probe", JSON.stringify(
      {images: document.images.length, broken, urls, durations})));
});
</script>"""


def chromium(page: Path, screenshot: Path | None = None) -> str:
    """The DOM of `page` after headless Chromium loaded it (and a screenshot of its top)."""
    with tempfile.TemporaryDirectory() as profile:
        cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               f"--user-data-dir={profile}", "--virtual-time-budget=5000", "--window-size=1100,1600",
               *([f"--screenshot={screenshot}"] if screenshot else ["--dump-dom"]), page.as_uri()]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


@requires_chromium
def test_chromium_shows_every_image_fetches_nothing_and_the_tables_hold_the_numbers(folders, tmp_path):
    text = report(folders, tmp_path / "report.html")
    probed = tmp_path / "probed.html"
    probed.write_text(text.replace("</body>", _PROBE + "</body>"))
    dom = chromium(probed)
    page = parse(dom)
    probe = json.loads(next(a["data-probe"] for t, a in page.tags if t == "body"))
    assert probe["images"] == sum(1 for t, _ in page.tags if t == "img") > 0
    assert probe["broken"] == []
    assert all(u.startswith("data:") for u in probe["urls"]), probe["urls"]
    assert len(probe["durations"]) == 2 and all(0.2 < d < 0.5 for d in probe["durations"]), probe["durations"]
    _numbers_in_tables(page, folders)
    shot = tmp_path / "shot.png"
    chromium(tmp_path / "report.html", shot)
    assert shot.read_bytes().startswith(PNG_MAGIC)
