"""Which OpenGL backend can render offscreen on this machine, found without risking the process.

`MUJOCO_GL` is honoured when set; otherwise GLFW is tried when there is a display, then EGL, then OSMesa.
A backend that cannot start may abort the whole process (GLFW without a display ends in a C++ abort), so
each candidate is first tried in a child process. The answer is cached per process, and the backend's
context is made directly (`mujoco.<backend>.GLContext`), so it works even though `import mujoco` already
bound its own default.
"""

from __future__ import annotations

import functools
import importlib
import os
import subprocess
import sys

from holodata.core.errors import HoloError

BACKENDS = ("glfw", "egl", "osmesa")
_ALIASES = {"": None, "enable": "glfw", "enabled": "glfw", "on": "glfw", "true": "glfw", "1": "glfw"}
_OFF = ("disable", "disabled", "off", "false", "0")
_PROBE = """
import importlib, sys
import mujoco
ctx = importlib.import_module("mujoco." + sys.argv[1]).GLContext(16, 16)
ctx.make_current()
con = mujoco.MjrContext(mujoco.MjModel.from_xml_string("<mujoco/>"), mujoco.mjtFontScale.mjFONTSCALE_100)
con.free()
ctx.free()
"""
PROBE_TIMEOUT_S = 60.0


def candidates(env: dict[str, str] | None = None) -> tuple[str, ...]:
    """Backends to try, in order, for the environment `env` (default: this process's)."""
    env = os.environ if env is None else env
    chosen = env.get("MUJOCO_GL", "").strip().lower()
    if chosen in _OFF:
        return ()
    chosen = _ALIASES.get(chosen, chosen)
    if chosen is not None:
        return (chosen,)
    has_display = bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"))
    return BACKENDS if has_display else BACKENDS[1:]


def probe(backend: str) -> str | None:
    """None when `backend` makes a MuJoCo rendering context in a child process, else why not (one line)."""
    if backend not in BACKENDS:
        return f"not one of {', '.join(BACKENDS)}"
    env = {**os.environ, "MUJOCO_GL": backend}
    try:
        run = subprocess.run([sys.executable, "-c", _PROBE, backend], env=env, capture_output=True, text=True,
                             timeout=PROBE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return f"no context within {PROBE_TIMEOUT_S:.0f} s"
    if run.returncode == 0:
        return None
    lines = [line.strip() for line in run.stderr.splitlines() if line.strip()]
    if not lines:
        return f"exit status {run.returncode}"
    return lines[-1] if len(lines[-1]) <= 120 else lines[-1][:120].rsplit(" ", 1)[0] + " ..."


@functools.cache
def choose() -> tuple[str | None, str]:
    """(the first backend that works, "") or (None, why none does: one line)."""
    tried = candidates()
    if not tried:
        return None, f"MUJOCO_GL={os.environ.get('MUJOCO_GL')} turns rendering off"
    why = []
    for backend in tried:
        problem = probe(backend)
        if problem is None:
            return backend, ""
        why.append(f"{backend}: {problem}")
    return None, f"no OpenGL backend renders offscreen here ({'; '.join(why)}); set MUJOCO_GL to one that works"


def gl_context(backend: str, width: int, height: int):
    """A current OpenGL context of `backend` for offscreen buffers of up to width x height pixels."""
    try:
        ctx = importlib.import_module(f"mujoco.{backend}").GLContext(width, height)
        ctx.make_current()
    except Exception as e:  # each backend fails in its own way (ImportError, RuntimeError, GL errors)
        raise HoloError(None, f"cannot make a {backend} OpenGL context: {str(e).splitlines()[0]}") from None
    return ctx
