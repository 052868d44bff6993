"""The small deployment-mode evaluation that `holo train` runs every `eval_every` iterations.

`count` windows of `seconds`, evenly spaced over all the windows of the training database as
`holo eval --window` cuts them, are run with the current policy in the training process, through `holo eval`'s
own clip loading, rollout and metrics: the numbers are that command's macro row for those windows (success
rate in %, MPKPE in mm, MPJPE in rad, root velocity error in mm/frame). The evaluation steps its own
deployment environment (nominal robot, flat floor, no noise) and draws from no random stream of training, so
a run with it is, bit for bit, the run without it.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

from holodata.core.errors import HoloError
from holodata.core.robot import g1
from holotrain.evaluation import report
from holotrain.evaluation.clips import EvalClip, find_clips, window_clips
from holotrain.evaluation.controllers import TorchPolicy
from holotrain.evaluation.runner import EvalSettings, evaluate_clip

# The macro-row metrics recorded, each under "eval_<name>".
EVAL_METRICS = ("success_rate_pct", "mpkpe_mm", "mpjpe_rad", "root_vel_err_mm_per_frame")


def spread_windows(db: str | os.PathLike, count: int, seconds: float) -> tuple[EvalClip, ...]:
    """`count` of the database's `seconds`-long windows (all of them when it has fewer), evenly spaced over
    the list of every clip's windows in order, so that long clips and every part of them are visited."""
    every = window_clips(find_clips(db), seconds, g1())
    n = min(count, len(every))
    if n == 0:
        raise HoloError(db, "no clip windows to evaluate during training")
    return tuple(every[i * len(every) // n] for i in range(n))


@dataclass(frozen=True)
class PeriodicEval:
    windows: tuple[EvalClip, ...]

    @classmethod
    def of_database(cls, db: str | os.PathLike, count: int, seconds: float) -> PeriodicEval:
        return cls(spread_windows(db, count, seconds))

    def __call__(self, policy) -> dict:
        """{"eval_<metric>": macro value, "eval_windows", "eval_s": wall time} for a live `Policy`."""
        start = time.perf_counter()
        controller = TorchPolicy(policy)
        settings = EvalSettings(policy="training", out=None)
        rows = [evaluate_clip(w, settings, controller=controller) for w in self.windows]
        macro = next(d for d in report.dataset_rows(rows) if d["dataset"] == report.MACRO)
        return {**{f"eval_{k}": macro[k] for k in EVAL_METRICS}, "eval_windows": len(rows),
                "eval_s": time.perf_counter() - start}
