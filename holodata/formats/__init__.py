"""The motions holo works on and the files they come in.

human (`HumanMotion`, holo's canonical human clip) · motion (`RobotMotion`, a G1 clip at 50 fps, and its body
states) · bvh, smpl (human sources: BVH, the AMASS SMPL family) · holonpz (HoloMotion's clip NPZ) · peers (the
robot formats of the peers: Unitree CSV, mjlab NPZ, GMR pickle).
"""
