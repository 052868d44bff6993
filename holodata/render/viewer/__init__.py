"""`holo view`: clips in the browser, on viser (the optional extra `holo[view]`, imported only by `serve`).

One module per part: `clip` (what is drawn, as plain arrays: `ClipView`, `ClipEntry`), `robot` (the G1's
meshes and their kinematics), `human` (skeleton and retarget targets), `overlays` (the score's per-frame
markers and timeline plots), `timeline` (frame slider, play, steps, speed, following camera), `cliplist`
(the sorted, filtered list of clips) and `app` (the page, and `serve`). `holodata.view` builds the clips from
files, databases, catalogs and eval folders.
"""

from holodata.render.viewer.app import HOST, Viewer, add_floor, check_port, require_viser, serve
from holodata.render.viewer.clip import ClipEntry, ClipView, Overlays, Skeleton, TargetLinks

__all__ = ["HOST", "ClipEntry", "ClipView", "Overlays", "Skeleton", "TargetLinks", "Viewer", "add_floor",
           "check_port", "require_viser", "serve"]
