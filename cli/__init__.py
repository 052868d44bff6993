"""The `holo` command line: a thin typer layer over holodata and holotrain.

This folder is installed as the package `holo_cli` (a top-level `cli` could clash with another project's);
its modules import each other relatively, so it also runs from a source tree.
"""
