"""Stage 6, catalog: what the corpus holds and where each clip came from.

clips (the Parquet clip catalog: provenance, scores, decision, artifact hashes; queries and verification) ·
sources (the manifests of the report's motion sources in `catalogs/`).
"""
