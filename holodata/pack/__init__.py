"""Stage 5, pack: accepted clips into a sharded HDF5 motion database in HoloMotion's layout, and reading it.

writer (`pack`: NPZ clips → shards and manifest) · motiondb (`MotionDB`: clips and training windows) ·
integrity (shard sha256 checks, cached per file state).
"""
