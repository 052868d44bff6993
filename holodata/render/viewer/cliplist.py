"""The viewer's clip list: the clips of a database, a catalog, an eval folder or several files, sorted worst first
(failed, rejected, warned, accepted, each by score; an eval's failures first, by MPKPE), best first or by name,
filtered by name and decision, one button per clip, in its decision's colour, that loads it.

At most `SHOWN` buttons are drawn at a time (a database may hold thousands of clips); the filter narrows
the rest down.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from holodata.render.plots import short_label
from holodata.render.viewer.clip import ClipEntry

SHOWN = 30
NAME_WIDTH = 24  # characters of a clip's name on its button (cut in the middle); the whole name is its tooltip
SORTS = ("worst first", "best first", "name")
ALL = "all"
# Button colours (Mantine's) by decision; clips without one are drawn in the default colour.
COLORS = {"accept": "green", "warn": "orange", "reject": "red", "error": "gray", "success": "green", "failure": "red"}


def ordered(entries: Sequence[ClipEntry], sort: str, text: str, decision: str) -> list[int]:
    """Indices into `entries` of the clips whose name holds `text` (any case) and whose decision is
    `decision` (or any, for `ALL`), in `sort` order."""
    text = text.strip().casefold()
    keep = [i for i, e in enumerate(entries)
            if text in e.name.casefold() and (decision == ALL or e.decision == decision)]
    if sort == "name":
        return sorted(keep, key=lambda i: entries[i].name)
    keep.sort(key=lambda i: (entries[i].rank, entries[i].name))
    return keep if sort == "worst first" else keep[::-1]


def label(entry: ClipEntry) -> str:
    return f"{entry.decision} {entry.value} · {short_label(entry.name, NAME_WIDTH)}"


class ClipList:
    """GUI of the clip list, in the current GUI container; `on_pick(i)` loads entry i."""

    def __init__(self, server, entries: Sequence[ClipEntry], on_pick: Callable[[int], None]):
        self.server = server
        self.entries = list(entries)
        self.on_pick = on_pick
        gui = server.gui
        decisions = sorted({e.decision for e in self.entries})
        self.text = gui.add_text("name contains", initial_value="")
        self.decision = gui.add_dropdown("decision", (ALL, *decisions), initial_value=ALL)
        self.sort = gui.add_dropdown("sort", SORTS, initial_value=SORTS[0])
        self.count = gui.add_markdown("")
        self.folder = gui.add_folder("clips", expand_by_default=True)
        self.buttons = []
        for control in (self.text, self.decision, self.sort):
            control.on_update(lambda _: self.refresh())
        self.refresh()

    def refresh(self) -> None:
        for b in self.buttons:
            b.remove()
        shown = ordered(self.entries, self.sort.value, self.text.value, self.decision.value)
        self.count.content = (f"{len(shown)} of {len(self.entries)} clips" if len(shown) <= SHOWN
                              else f"the first {SHOWN} of {len(shown)} matching clips (of {len(self.entries)}); "
                                   "narrow the filter for the others")
        self.buttons = []
        with self.folder:
            for i in shown[:SHOWN]:
                e = self.entries[i]
                b = self.server.gui.add_button(label(e), color=COLORS.get(e.decision),
                                               hint=f"{e.name}: {e.decision}. {e.reasons or 'no reasons'}")
                b.on_click(lambda _, i=i: self.on_pick(i))
                self.buttons.append(b)
