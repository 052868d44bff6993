"""Stage 2, retarget: human → G1 with scaled targets, contact-aware feet and differential IK in mink.

Pipeline of one clip (every frame 50 fps, world frame Z-up, m, rad, quaternions w x y z), one module a step:

0. `config`: the mapping (which robot body follows which human joint, and how), data in
   `configs/retarget_<skeleton>.toml`, read by `load_config`; `rest`: both skeletons at rest.
1. `targets.build_targets`: per robot body a target position and orientation. The trunk (hips, torso,
   shoulders) is the robot's own rest geometry turned by the human's rotations; limbs follow the human's bones,
   each scaled to the robot's segment length; the root trajectory gets the scale that puts the scaled ankles at
   the robot's foot height wherever `detect_contacts` finds a human foot planted (low and slow).
2. `targets.plant_feet`: while planted, the robot foot target lies on the floor (sole at z = 0), turns about the
   heel or ball the human turns about, and moves only once the human's foot has moved `slide_tol_m`; it eases
   in and out of contact.
3. `solver.Retargeter.solve`: per frame, mink `FrameTask`s + a `PostureTask` towards the default pose, under
   mink's `ConfigurationLimit` and a joint `VelocityLimit`, and the `limits` module's `FloorLimit` and
   `SelfCollisionLimit`, all passed to `mink.solve_ik` by keyword. Each frame is warm-started from the previous
   one and solved at most `max_iters` times, stopping early by a rule on the weighted task error.
4. `report.retarget_report`: key-body error against the scaled human targets, foot-contact error, joint-limit
   violations, floor penetration, self-collision, jerk.

`clip` runs the steps on one `HumanMotion` (`retarget`), one file, resumable (`retarget_file`), or a batch of
files in worker processes (`retarget_files`).
"""
