"""`holo export` (policy checkpoint -> ONNX step graph) and `holo policy info` (parameter counts)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from holodata.core.errors import HoloError
from holodata.core.files import atomic_write

from .common import console, fail, print_json, stdout

policy_app = typer.Typer(help="The MoE Transformer policy.", no_args_is_help=True)

# onnxruntime and PyTorch differ by float32 rounding only; anything larger is an export bug.
EXPORT_TOLERANCE = 1e-4


def export(
    policy: Annotated[Path, typer.Option("--policy", help="Checkpoint written by holotrain (save_policy).")],
    out: Annotated[Path, typer.Option("--out", help="ONNX file to write.")],
    check: Annotated[bool, typer.Option("--check/--no-check", help="Compare onnxruntime to torch.")] = True,
    json_out: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """Export the policy's step function (normaliser, KV cache, position) to ONNX, opset 17.

    The G1's joint order, default pose, action scale, kp and kd go into the model's metadata.

    Example: holo export --policy runs/g1/model_5000.pt --out policy.onnx
    """
    from holotrain.export import check_onnx, export_onnx
    from holotrain.policy import load_policy

    try:
        model = load_policy(policy)
        try:
            with atomic_write(out) as tmp:
                export_onnx(model, tmp, interface=model.interface)
                error = check_onnx(model, tmp) if check else None
                if error is not None and error > EXPORT_TOLERANCE:
                    raise HoloError(out, f"onnxruntime differs from PyTorch by {error:.2e}")
        except OSError as e:
            raise HoloError(out, f"cannot write: {e.strerror or e}") from None
    except HoloError as e:
        fail(e)
    summary = {"policy": str(policy), "out": str(out), "max_abs_error": error,
               "bytes": out.stat().st_size}
    if json_out:
        print_json(summary)
        return
    checked = f", onnxruntime matches PyTorch to {error:.1e}" if error is not None else ""
    console.print(f"wrote {out} ({summary['bytes'] / 1e6:.1f} MB){checked}", highlight=False)


@policy_app.command("info")
def info(
    config: Annotated[str, typer.Option("--config", help="paper or compact.")] = "compact",
    policy: Annotated[Path | None, typer.Option("--policy", help="Use this checkpoint's config.")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the counts as JSON.")] = False,
) -> None:
    """Print total and active (per token) parameter counts of a policy configuration.

    Example: holo policy info --config paper
    """
    from holotrain.config import PolicyConfig
    from holotrain.policy import load_policy, param_counts

    configs = {"paper": PolicyConfig.paper, "compact": PolicyConfig.compact}
    try:
        if policy is not None:
            cfg, config = load_policy(policy).cfg, str(policy)
        elif config in configs:
            cfg = configs[config]()
        else:
            raise HoloError(None, f"unknown --config {config!r}; choose paper or compact")
    except HoloError as e:
        fail(e)
    counts = param_counts(cfg)
    if json_out:
        print_json({"config": config, **counts})
        return
    stdout.print(f"{config}: d_model {cfg.d_model}, {cfg.n_heads}/{cfg.n_kv_heads} heads, "
                 f"{cfg.n_layers} layer(s), context {cfg.context}, {cfg.n_experts} experts "
                 f"(hidden {cfg.expert_hidden}, top-{cfg.top_k}) + shared", highlight=False)
    stdout.print(f"actor parameters:  {counts['total']:>13,}", highlight=False)
    stdout.print(f"active per token:  {counts['active']:>13,}", highlight=False)
    stdout.print(f"auxiliary heads:   {counts['aux']:>13,}  (training only)", highlight=False)
    stdout.print(f"critic:            {counts['critic']:>13,}  (training only)", highlight=False)


def register(app: typer.Typer) -> None:
    app.command("export")(export)
    app.add_typer(policy_app, name="policy")
