"""Headless Chromium driven over the DevTools protocol (a websocket; `websockets` comes with viser): load a page,
read its DOM, click and drag as a user does, and take screenshots. Software WebGL (SwiftShader): no GPU here."""

from __future__ import annotations

import base64
import io
import itertools
import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
requires_chromium = pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (Debian: apt-get install "
                                                                "chromium); the browser checks need it")


class Page:
    """One Chromium tab of `width` × `height` CSS pixels at `url`; close it with `close()`."""

    def __init__(self, url: str, width: int = 1200, height: int = 800):
        from websockets.sync.client import connect

        self._profile = tempfile.TemporaryDirectory()
        cmd = [CHROMIUM, "--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
               "--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-component-update",
               "--disable-sync", f"--user-data-dir={self._profile.name}", f"--window-size={width},{height}",
               "--remote-debugging-port=0", "about:blank"]
        # A session of its own: closing ends Chromium's helper processes too (its crash handler outlives it).
        self._proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            port_file = Path(self._profile.name) / "DevToolsActivePort"
            deadline = time.monotonic() + 60
            while not (port_file.is_file() and len(port_file.read_text().split()) >= 2):
                assert self._proc.poll() is None, "chromium exited"
                assert time.monotonic() < deadline, "chromium opened no DevTools port within 60 s"
                time.sleep(0.1)
            port = int(port_file.read_text().split()[0])
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=30) as r:
                target = next(t for t in json.load(r) if t["type"] == "page")
            self._ws = connect(target["webSocketDebuggerUrl"], max_size=None, open_timeout=30)
            self._ids = itertools.count(1)
            self.call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1,
                      mobile=False)
            self.call("Page.navigate", url=url)
        except BaseException:
            self.close()
            raise

    def call(self, method: str, **params) -> dict:
        """One DevTools command and its result (events that arrive meanwhile are dropped)."""
        i = next(self._ids)
        self._ws.send(json.dumps({"id": i, "method": method, "params": params}))
        while True:
            msg = json.loads(self._ws.recv(timeout=120))
            if msg.get("id") == i:
                assert "error" not in msg, (method, msg["error"])
                return msg["result"]

    def js(self, expression: str):
        """The value of a JavaScript expression in the page (promises awaited)."""
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        assert "exceptionDetails" not in result, result["exceptionDetails"]
        return result["result"].get("value")

    def text(self) -> str:
        return self.js("document.body ? document.body.innerText : ''") or ""

    def wait_text(self, needle: str, timeout: float = 120.0) -> None:
        deadline = time.monotonic() + timeout
        while needle not in self.text():
            assert time.monotonic() < deadline, f"{needle!r} not on the page in {timeout:g} s: {self.text()[:500]!r}"
            time.sleep(0.25)

    def click_button(self, label: str) -> None:
        """Click the button whose text is `label`."""
        found = self.js(f"""(() => {{
            const b = [...document.querySelectorAll('button')].find(b => b.innerText.trim() === {json.dumps(label)});
            if (b) b.click();
            return !!b; }})()""")
        assert found, f"no button {label!r}"

    def click_checkbox(self, label: str) -> None:
        """Click the checkbox labelled `label`."""
        found = self.js(f"""(() => {{
            const c = [...document.querySelectorAll('input[type=checkbox]')]
                .find(c => c.labels && c.labels[0] && c.labels[0].innerText.trim() === {json.dumps(label)});
            if (c) c.click();
            return !!c; }})()""")
        assert found, f"no checkbox {label!r}"

    def click_slider(self, index: int, fraction: float) -> None:
        """Press and release the mouse on slider `index` (in page order) at `fraction` of its track."""
        box = self.js(f"""(() => {{
            const r = document.querySelectorAll('.mantine-Slider-root')[{index}].getBoundingClientRect();
            return [r.left, r.width, r.top + r.height / 2]; }})()""")
        x, y = box[0] + fraction * box[1], box[2]
        for kind in ("mousePressed", "mouseReleased"):
            self.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", clickCount=1)

    def screenshot(self) -> np.ndarray:
        """The page as RGB floats in [0, 1], (H, W, 3)."""
        from matplotlib.image import imread

        png = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        return imread(io.BytesIO(png), format="png")[..., :3]

    def settled(self, region: tuple[slice, slice] = (slice(None), slice(None)), tries: int = 40) -> np.ndarray:
        """A screenshot once `region` of the page stops changing: two in a row alike, 0.5 s apart (counted in
        screenshots, not seconds: software WebGL on a busy machine takes seconds for one)."""
        time.sleep(0.5)
        last = self.screenshot()[region]
        for _ in range(tries):
            time.sleep(0.5)
            shot = self.screenshot()[region]
            if changed(shot, last) == 0.0:
                return shot
            last = shot
        raise AssertionError(f"the page did not settle in {tries} screenshots")

    def close(self) -> None:
        if getattr(self, "_ws", None) is not None:
            self._ws.close()
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(self._proc.pid, sig)
                self._proc.wait(timeout=30)
                break
            except ProcessLookupError:
                break
            except subprocess.TimeoutExpired:
                continue
        self._profile.cleanup()


def changed(a: np.ndarray, b: np.ndarray) -> float:
    """Share of pixels that differ clearly between two pictures."""
    return float(np.mean(np.abs(a - b).max(axis=-1) > 0.1))
