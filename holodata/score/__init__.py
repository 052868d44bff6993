"""Stage 4, score: quality scores and an accept / warn / reject decision per clip.

scorer (`ScoreConfig`, `Scorer`, the kinematic and contact scores, the decision) · dynamics (inverse dynamics
for the physical scores) · tables (a set's scores as a Parquet table and histograms).
"""
