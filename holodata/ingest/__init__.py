"""Stage 1, import: any supported source file to a canonical motion.

importer (human formats → `HumanMotion`, `holo import`) · convert (robot formats → `RobotMotion`, `holo convert`).
"""
