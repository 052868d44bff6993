"""The report's motion-source manifests (`*.toml`), installed with holo as the package `holo_catalogs`."""
