"""The base layer every stage builds on; it imports nothing else of holodata.

errors (one-line `HoloError`) · files (atomic writes, sha256) · rotations (w x y z quaternions) · robot (the G1:
constants and MuJoCo models) · contacts (floor penetration and self-collision of a robot pose) · config (TOML
files into frozen dataclasses) · npzio (NPZ files without pickles) · inputs (files, globs and folders) · workers
(the process pool) · stamps (code versions and stage caching).
"""
