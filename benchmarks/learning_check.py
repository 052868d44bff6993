"""Learning check: does `holo train` (compact preset) learn to track the walking clip it trains on?

    python benchmarks/learning_check.py [--minutes 60] [--iterations N] [--out DIR] [--clip CSV] [--window 10]
                                        [--workers 2] [--train-args "--envs 8 --config my.toml"] [--json]

Runs the user's commands one after the other, each as its own `holo` process: `holo convert` of the clip
(default: the Unitree CSV walk1_subject1, 4.4 minutes of varied walking), `holo pack`, `holo train --minutes`
(at most `--minutes` of training, or `--iterations`), then `holo eval --window` in deployment mode on that
clip for the run's last checkpoint and for pd-replay. `--train-args` is passed on to `holo train` as it is
(shell-split). `--out DIR` keeps everything (DIR/npz, DIR/db, DIR/run with learning_curve.png, DIR/eval_*);
without it a temporary folder is used and deleted.

The last line of stdout (with `--json`) is one JSON object:
  minutes        wall-clock minutes of `holo train` (measured; `budget_minutes` is what was asked)
  env_steps      environment steps trained; `iterations` the iterations
  checkpoint     the evaluated checkpoint (its path is gone unless `--out` kept it; `out` says)
  curve          per periodic evaluation of the run (and its last iteration): iteration, env_steps,
                 episode_length (mean of recent episodes, steps), success_rate, mpkpe_mm, mpjpe_rad, eval_s
  trained, pd_replay   the macro row of `holo eval --window` over the clip's windows: success_rate (a
                 fraction of windows, 0 to 1), mpkpe_mm, mpjpe_rad, root_vel_err_mm_per_frame, windows
  seconds        wall time of each stage
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from holodata.core.files import json_safe

REPO = Path(__file__).resolve().parents[1]
WALK = REPO.parent / "shared" / "data" / "g1_csv" / "walk1_subject1.csv"
EVAL_KEYS = ("mpkpe_mm", "mpjpe_rad", "root_vel_err_mm_per_frame")


class StageFailed(RuntimeError):
    pass


def holo(*args: str) -> str:
    """Run `holo ARGS` in a fresh process (its progress goes to our stderr); returns its stdout."""
    cmd = [sys.executable, "-m", "cli.app", *args]
    done = subprocess.run(cmd, cwd=REPO, stdout=subprocess.PIPE, text=True)
    if done.returncode != 0:
        raise StageFailed(f"holo {args[0]} failed (exit {done.returncode}): {shlex.join(cmd[3:])}")
    return done.stdout


def summary_of(eval_stdout: str) -> dict:
    """The macro row of `holo eval --json`, success as a fraction."""
    macro = json.loads(eval_stdout.strip().splitlines()[-1])["macro"]
    return {"success_rate": macro["success_rate_pct"] / 100.0, **{k: macro[k] for k in EVAL_KEYS},
            "windows": macro["clips"]}


def curve_of(metrics_file: Path) -> list[dict]:
    """The periodic evaluations of the run and its last iteration, from metrics.jsonl."""
    rows = [json.loads(line) for line in metrics_file.read_text(encoding="utf-8").splitlines()]
    out = []
    for i, m in enumerate(rows):
        if "eval_mpkpe_mm" not in m and i != len(rows) - 1:
            continue
        point = {"iteration": m["iteration"], "env_steps": m["total_steps"], "episode_length": m["episode_length"]}
        if "eval_mpkpe_mm" in m:
            point.update(success_rate=m["eval_success_rate_pct"] / 100.0, mpkpe_mm=m["eval_mpkpe_mm"],
                         mpjpe_rad=m["eval_mpjpe_rad"], eval_s=m["eval_s"])
        out.append(point)
    return out


def check(root: Path, args) -> dict:
    seconds: dict[str, float] = {}
    t = time.perf_counter()
    holo("convert", str(args.clip), "--out", str(root / "npz"))
    holo("pack", str(root / "npz"), "--out", str(root / "db"))
    seconds["convert_pack"] = time.perf_counter() - t

    run = root / "run"
    t = time.perf_counter()
    holo("train", "--db", str(root / "db"), "--out", str(run), "--iterations", str(args.iterations),
         "--minutes", str(args.minutes), *shlex.split(args.train_args))
    seconds["train"] = time.perf_counter() - t

    ckpt = run / "checkpoints" / "last.pt"
    results = {}
    for name, policy in (("trained", str(ckpt)), ("pd_replay", "pd-replay")):
        t = time.perf_counter()
        stdout = holo("eval", "--policy", policy, "--motions", str(root / "db"), "--window", str(args.window),
                      "--out", str(root / f"eval_{name}"), "--workers", str(args.workers), "--render", "none",
                      "--json")
        seconds[f"eval_{name}"] = time.perf_counter() - t
        results[name] = summary_of(stdout)

    curve = curve_of(run / "metrics.jsonl")
    evals = [p["eval_s"] for p in curve if "eval_s" in p]
    seconds["periodic_eval_mean"] = sum(evals) / len(evals) if evals else None
    return {
        "minutes": seconds["train"] / 60.0, "budget_minutes": args.minutes,
        "env_steps": curve[-1]["env_steps"], "iterations": curve[-1]["iteration"],
        "checkpoint": str(ckpt), "out": str(args.out) if args.out else None,
        "window_s": args.window, "curve": curve, **results, "seconds": seconds,
    }


def report(res: dict) -> str:
    lines = [f"trained {res['minutes']:.1f} min, {res['env_steps']:,} env steps, {res['iterations']} iterations",
             f"{'':10} {'success':>8} {'MPKPE mm':>9} {'MPJPE rad':>10} {'vel mm/f':>9}"]
    for name in ("trained", "pd_replay"):
        r = res[name]
        lines.append(f"{name:10} {100 * r['success_rate']:7.1f}% {r['mpkpe_mm']:9.1f} {r['mpjpe_rad']:10.4f} "
                     f"{r['root_vel_err_mm_per_frame']:9.2f}")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="training budget (holo train --minutes)")
    ap.add_argument("--iterations", type=int, default=1_000_000, help="training iterations at most")
    ap.add_argument("--out", type=Path, default=None, help="keep everything in this folder")
    ap.add_argument("--clip", type=Path, default=WALK, help="the Unitree CSV clip to train and evaluate on")
    ap.add_argument("--window", type=float, default=10.0, help="holo eval --window (s)")
    ap.add_argument("--workers", type=int, default=2, help="holo eval --workers")
    ap.add_argument("--train-args", default="", help="more holo train options, one shell-quoted string")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    try:
        if args.out is not None:
            if args.out.exists() and any(args.out.iterdir()):
                raise StageFailed(f"{args.out}: not empty (pick a new --out)")
            res = check(args.out, args)
        else:
            with tempfile.TemporaryDirectory(prefix="learning_check_") as tmp:
                res = check(Path(tmp), args)
    except StageFailed as e:
        print(f"learning_check: {e}", file=sys.stderr)
        return 1
    print(json.dumps(json_safe(res), allow_nan=False) if args.json else report(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
