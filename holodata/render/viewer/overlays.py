"""The score's per-frame findings in the viewer: markers on the robot at the current frame, a line of text
about it, and timeline plots of the whole clip (uPlot charts in viser's panel) with the current frame marked.

Markers: green dots on the floor under each sole sphere that touches it; red dots where a collision geom is
below the floor; orange dots where two bodies interpenetrate, with a line between the two bodies; a purple
dot at each joint whose torque reaches its effort limit (light purple from `NEAR_LIMIT` of it).
"""

from __future__ import annotations

import numpy as np

from holodata.render.viewer.clip import Overlays

CONTACT_COLOR = (40, 170, 70)
FLOOR_COLOR = (225, 30, 30)
SELF_COLOR = (255, 140, 0)
TORQUE_COLOR = (130, 20, 200)
NEAR_COLOR = (200, 150, 240)
NEAR_LIMIT = 0.8  # torque / limit from which a joint is marked, light
GROUP_COLORS = {"legs": "#1f77b4", "waist": "#2ca02c", "arms": "#d62728", "wrists": "#9467bd"}
RATIO_TOP = 2.0  # the torque plot's y range ends here; larger ratios are drawn at its edge
# The rows of the event chart, top to bottom ("deep": below the floor by the score's counting depth or more).
EVENT_ROWS = ("left foot", "right foot", "deep in floor", "self-collision")
_EVENT_COLORS = ("#2a9d4a", "#58b86f", "#e11d1d", "#ff8c00")
EVENT_HALF = 0.3  # a row's wave spans its label's height ± this
LEGEND = ("green: sole on the floor · red: below the floor · orange: self-collision · purple: joint torque at "
          f"its limit (light: ≥ {NEAR_LIMIT:g})")
_EMPTY = np.zeros((0, 3))


def _cloud(server, name: str, size: float, shape: str = "circle"):
    return server.scene.add_point_cloud(name, _EMPTY, (0, 0, 0), point_size=size, point_shape=shape,
                                        point_shading="flat", precision="float32")


def _set(cloud, points: np.ndarray, colors: np.ndarray | tuple) -> None:
    cloud.points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    cloud.colors = np.broadcast_to(np.asarray(colors, dtype=np.uint8), cloud.points.shape).copy()
    cloud.visible = len(cloud.points) > 0


class OverlayMarkers:
    """The markers of the current frame."""

    def __init__(self, server):
        self.soles = _cloud(server, "/overlays/soles", 0.035)
        self.floor = _cloud(server, "/overlays/floor", 0.05)
        self.self_points = _cloud(server, "/overlays/self", 0.05)
        self.self_lines = server.scene.add_line_segments("/overlays/self_lines", np.zeros((0, 2, 3)), SELF_COLOR,
                                                         thickness=0.01)
        self.torque = _cloud(server, "/overlays/torque", 0.06)
        self.overlays: Overlays | None = None

    def load(self, overlays: Overlays | None) -> None:
        self.overlays = overlays

    def hide(self) -> None:
        for h in (self.soles, self.floor, self.self_points, self.self_lines, self.torque):
            h.visible = False

    def draw(self, t: int, body_pos: np.ndarray, joint_pos: np.ndarray, visible: bool) -> None:
        """Frame t's markers; body_pos (B, 3) and joint_pos (29, 3) m: the robot's bodies and hinges at t."""
        o = self.overlays
        if o is None or not visible:
            self.hide()
            return
        down = o.sole_points_w[t][o.sole_contact[t]].copy()
        down[:, 2] = 0.003  # on the floor, under the sphere, so that the foot's mesh does not hide it
        _set(self.soles, down, CONTACT_COLOR)
        c = o.frame_contacts(t)
        floor, selfc = c[o.contact_floor[c]], c[~o.contact_floor[c]]
        _set(self.floor, o.contact_pos_w[floor], FLOOR_COLOR)
        _set(self.self_points, o.contact_pos_w[selfc], SELF_COLOR)
        pairs = o.contact_bodies[selfc]
        self.self_lines.points = np.stack([body_pos[pairs[:, 0]], body_pos[pairs[:, 1]]], axis=1).astype(np.float32)
        self.self_lines.colors = np.broadcast_to(np.array(SELF_COLOR, np.uint8), (len(pairs), 2, 3)).copy()
        self.self_lines.visible = len(pairs) > 0
        if o.torque_ratio is None:
            self.torque.visible = False
            return
        r = np.nan_to_num(o.torque_ratio[t], nan=0.0)
        marked = r >= NEAR_LIMIT
        colors = np.where((r[marked] >= 1.0)[:, None], TORQUE_COLOR, NEAR_COLOR)
        _set(self.torque, joint_pos[marked], colors)


def frame_text(o: Overlays | None, t: int) -> str:
    """One Markdown line about frame t: feet on the floor, depth below it, self-collision pairs, torque / limit
    per joint group."""
    if o is None:
        return ""
    feet = " ".join(f"{side} {'●' if on else '○'}" for side, on in zip("LR", o.foot_contact[t], strict=False))
    parts = [f"feet {feet}"]
    if o.penetration_m[t] > 0:
        parts.append(f"below floor {100 * o.penetration_m[t]:.1f} cm")
    c = o.frame_contacts(t)
    pairs = sorted({tuple(sorted(o.body_names[b] for b in o.contact_bodies[i])) for i in c if not o.contact_floor[i]})
    if pairs:
        parts.append("self-collision " + ", ".join(f"{a} ↔ {b}" for a, b in pairs))
    ratios = {g: r[t] for g, r in o.group_ratio().items()}
    if ratios:
        parts.append("torque/limit " + " ".join(f"{g} {'–' if np.isnan(v) else f'{v:.2f}'}"
                                                for g, v in ratios.items()))
    return " · ".join(parts)


def _now(n: int, t: int, y: float) -> np.ndarray:
    """A series that is only the point (t, y): the current frame's mark."""
    out = np.full(n, np.nan)
    out[t] = y
    return out


_NOW_SERIES = {"label": "this frame", "stroke": "#000", "width": 0, "points": {"show": True, "size": 9, "fill": "#000"}}


class TimelinePlots:
    """uPlot charts of the clip in viser's panel: events (feet, floor, self-collision), depth below the floor
    and torque / effort limit per joint group; `mark(t)` moves the current frame's dot."""

    def __init__(self, server):
        self.server = server
        self.handles = []
        self._data: list[tuple[tuple[np.ndarray, ...], float]] = []

    def load(self, o: Overlays | None, fps: float) -> None:
        for h in self.handles:
            h.remove()
        self.handles, self._data = [], []
        if o is None:
            return
        n = len(o.penetration_m)
        x = np.arange(n) / fps
        # Events as one square wave per row, high while it happens, the first row on top. (uPlot breaks a line
        # at null only, which viser's float arrays cannot hold: a NaN is bridged.)
        flags = (o.foot_contact[:, 0], o.foot_contact[:, 1], o.penetration_m > o.deep_m, o.self_collision)
        rows = len(EVENT_ROWS)
        events = tuple(rows - i + np.where(f, EVENT_HALF, -EVENT_HALF) for i, f in enumerate(flags))
        series = [{"label": "t"}, *({"label": name, "stroke": color, "width": 2, "fill": color + "40",
                                     "fillTo": rows - i - EVENT_HALF, "points": {"show": False}}
                                    for i, (name, color) in enumerate(zip(EVENT_ROWS, _EVENT_COLORS, strict=True)))]
        # uPlot labels split k with values[k]: splits 1..rows from the bottom row up.
        self._add(f"contacts per frame (deep: > {100 * o.deep_m:g} cm)", x, events, series, (0.5, rows + 0.5),
                  {"splits": list(range(1, rows + 1)), "values": list(EVENT_ROWS[::-1]), "size": 90})
        depth = 100 * o.penetration_m
        top = max(1.0, float(depth.max()) * 1.1)
        self._add("deepest geom below the floor (cm)", x, (depth,),
                  [{"label": "t"}, {"label": "cm", "stroke": "#e11d1d", "width": 1.5, "fill": "rgba(225,29,29,0.15)"}],
                  (0.0, top), {"size": 40})
        groups = o.group_ratio()
        if groups:
            # 0 where the score does not judge a group's torques (as it counts them), not NaN: a gap is bridged.
            lines = tuple(np.minimum(np.nan_to_num(r, nan=0.0), RATIO_TOP) for r in groups.values()) + (np.ones(n),)
            judged = {g: bool(np.isfinite(r).all()) for g, r in groups.items()}
            series = [{"label": "t"}, *({"label": g if judged[g] else f"{g} (0: not judged)",
                                         "stroke": GROUP_COLORS.get(g, "#555"), "width": 1.2} for g in groups),
                      {"label": "limit", "stroke": "#888", "width": 1, "dash": [4, 4]}]
            self._add("torque / effort limit, largest per group", x, lines, series, (0.0, RATIO_TOP), {"size": 40},
                      legend=True)

    def _add(self, title: str, x: np.ndarray, ys: tuple[np.ndarray, ...], series: list, y_range: tuple,
             axis_y: dict, legend: bool = False) -> None:
        """One chart of `ys` over time `x` (s); `legend`: name the series under it (else the title or the
        axis does)."""
        lo, hi = y_range
        top = lo + 0.98 * (hi - lo)  # the current frame's dot, just under the top
        data = (x, *ys)
        self._data.append((data, top))
        self.handles.append(self.server.gui.add_uplot(
            (*data, _now(len(x), 0, top)), (*series, _NOW_SERIES), title=title, aspect=2.0,
            # Headroom above the range, so that neither the dot nor the top tick's label is cut off.
            scales={"x": {"time": False}, "y": {"range": [lo, hi + 0.06 * (hi - lo)]}},
            axes=({"label": "s", "size": 28}, axis_y), legend={"show": legend, "live": False}))

    def mark(self, t: int) -> None:
        for h, (data, top) in zip(self.handles, self._data, strict=True):
            h.data = (*data, _now(len(data[0]), t, top))
