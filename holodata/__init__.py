"""holodata: holo's motion data, in layers: core, formats and render, then the stages in pipeline order (ingest,
retarget, validate, score, pack, catalog) and the pipeline that runs them. No training code, no torch."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("holo")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+source"
