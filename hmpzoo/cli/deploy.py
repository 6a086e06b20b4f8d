"""`hmpzoo deploy onnx POLICY --out FILE.onnx [--opset N]`: export a trained policy for a robot controller."""

from __future__ import annotations

from pathlib import Path

import typer

from hmpzoo.cli.errors import register

register(
    "hmpzoo.zoo.manifest:ZooError",
    "hmpzoo.zoo.checkpoint:CheckpointError",
    "hmpzoo.deploy.onnx:ExportError",
)

app = typer.Typer(help="Deployment: export trained policies.", no_args_is_help=True)


@app.callback()
def _group() -> None:
    """Deployment: export trained policies (ONNX, with the deployment contract in the file)."""


@app.command("onnx")
def onnx_cmd(
    policy: str = typer.Argument(..., help="policy folder (config.json + model.safetensors), zoo id or hf:// ref"),
    out: Path = typer.Option(..., "--out", "-o", help="the .onnx file to write"),
    opset: int = typer.Option(None, "--opset", help="ONNX opset, 18..23 (default 18: onnxruntime >= 1.14)"),
    check: bool = typer.Option(
        True, "--check/--no-check", help="compare onnxruntime with torch on random observations before keeping it"
    ),
) -> None:
    """Export a policy to one ONNX file: raw observations in (normalisers inside), joint actions out.

    Inputs proprio (N, 93), history (N, H, 93), command (N, C); output actions (N, 29).

    A code policy also outputs codes (N, M); its frozen HMP decoder is in the graph.

    The metadata holds the deployment contract from config.json (joints, kp, kd, action scale, nominal pose, dt).
    """
    from hmpzoo.deploy.onnx import DEFAULT_OPSET, export
    from hmpzoo.zoo.refs import resolve

    r = export(resolve(policy), out, opset=DEFAULT_OPSET if opset is None else opset, check=check)
    checked = f", max |onnxruntime - torch| {r.max_abs_error['actions']:.1e}" if r.max_abs_error else ""
    print(f"wrote {r.path} ({r.size / 1e6:.2f} MB, sha256 {r.sha256}, opset {r.opset}{checked})")
