"""ONNX export of a saved policy folder: one ``.onnx`` file from observations to joint actions.

Inputs (float32, batch N dynamic): ``proprio`` p_t (N, 93), ``history`` [p_{t-H} .. p_{t-1}] (N, H, 93) oldest
first, ``command`` (N, C) (the expert's motion command, C = 64; a task policy's command, C = 3). Every observation
normaliser is in the graph, with the statistics frozen at training as constants, so the controller feeds raw
observations. Graphs by ``model_type`` (config.json):

    expert, joint_policy   a = MLP([p̄, H(p̄_hist), c̄])                              -> actions (N, 29)
    code_policy            eta = H_hmp(history)                                  the frozen HMP's history encoder
                           codes = argmax_k F(p̄, eta, c̄)^(m), m < M_act; -1 beyond -> codes (N, M) float32
                           a = D(p, eta, P(p, eta) + sum_{m < M_act} e^(m)_{codes^(m)})  -> actions (N, 29)

The controller then applies ``joint target = nominal_joint_pos + action_scale * actions`` and tracks it with PD
gains kp, kd at ``control_dt``. Those numbers are in the file's ``metadata_props``, copied from the checkpoint's
config.json (never typed in here), each value a JSON string:

    hmpzoo.deployment_contract   config.json's ``contract``, verbatim: robot, robot_hash, joint_names,
                                 nominal_joint_pos, action_scale, kp, kd, effort_limit, control_dt, training, ...
    hmpzoo.export                model_type, dims, the sha256 of the checkpoint files (and of the HMP copy),
                                 input/output shapes, ``joint_target`` (the formula above), opset, versions

Loading goes through the models' own strict loaders (``hmpzoo.zoo.checkpoint``: safetensors only, keys, shapes,
dtypes, finite values; a code policy's HMP copy is sha256-checked by ``load_with_hmp``), and a contract that is
missing keys or does not fit the action dimension is refused, all before anything is exported.
``torch_reference`` runs the same checkpoint through the torch inference path that evaluation uses, and
``max_abs_error`` compares it with onnxruntime.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import logging
import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from hmpzoo import __version__
from hmpzoo.models.code_policy import CodePolicy, load_with_hmp
from hmpzoo.models.distributions import MultiCategoricalDistribution
from hmpzoo.models.expert import ExpertPolicy, deployment_contract
from hmpzoo.models.hmp import HMP
from hmpzoo.models.joint_policy import JointPolicy
from hmpzoo.utils.files import atomic_write_bytes
from hmpzoo.zoo.checkpoint import CheckpointError, read_config

DEFAULT_OPSET = 18  # onnxruntime >= 1.14, TensorRT >= 10; the lowest opset torch's (dynamo) exporter emits
MIN_OPSET, MAX_OPSET = 18, 23
CHECK_ATOL = 1e-4  # what ``export(check=True)`` accepts between onnxruntime and torch (measured: ~1e-7)
EXPORT_FORMAT = 1
INPUTS = ("proprio", "history", "command")
BATCH = "batch"  # the name of the dynamic first axis of every input and output
META_CONTRACT, META_EXPORT = "hmpzoo.deployment_contract", "hmpzoo.export"
JOINT_TARGET = "joint target = nominal_joint_pos + action_scale * actions"
JOINT_SPACE = {"expert": ExpertPolicy, "joint_policy": JointPolicy}
EXPORTABLE = (*JOINT_SPACE, "code_policy")


class ExportError(RuntimeError):
    """The export itself cannot be done (opset, missing package, exporter failure); str() is one line."""


@dataclass
class Loaded:
    """A checkpoint ready to export: ``graph`` maps (proprio, history, command) to ``outputs``."""

    folder: Path
    config: dict  # config.json as read
    graph: nn.Module
    outputs: tuple[str, ...]  # ("actions",) or ("actions", "codes")
    dims: dict[str, int]  # obs, history, command, action (+ stages, codes, active_depth for a code policy)


class CodePolicyGraph(nn.Module):
    """(proprio (N, 93), history (N, H, 93), command (N, C)) -> (actions (N, 29), codes (N, M) float32).

    The code policy's argmax (the training distribution's exportable deterministic output: -1 beyond M_act) and
    the frozen HMP: eta from its history encoder, the codebook sum of the active stages, its decoder. Same result
    as ``CodePolicy.indices`` then ``HMPAction.decode``, without the data-dependent index checks (an argmax over
    K codes is always a valid code).
    """

    def __init__(self, policy: CodePolicy, hmp: HMP) -> None:
        super().__init__()
        m, k = policy.dims["stages"], policy.dims["codes"]
        self.policy, self.hmp, self.active_depth = policy, hmp, policy.active_depth
        self.argmax = MultiCategoricalDistribution(m, k, policy.active_depth).as_deterministic_output_module()

    def forward(self, proprio: Tensor, history: Tensor, command: Tensor) -> tuple[Tensor, Tensor]:
        eta = self.hmp.encode_history(history)  # (N, de)
        codes = self.argmax(self.policy(proprio, eta, command))  # (N, M) float32, -1 beyond M_act
        idx = codes.long()
        embed = self.hmp.rvq.embed  # (M, K, d)
        yhat = embed[0][idx[:, 0]]
        for m in range(1, self.active_depth):  # summed stage by stage, in ResidualVQ.lookup's order
            yhat = yhat + embed[m][idx[:, m]]
        return self.hmp.decode(proprio, None, yhat.to(proprio.dtype), eta=eta), codes


def load(folder: str | os.PathLike[str]) -> Loaded:
    """Load a policy folder strictly and check its deployment contract; raises CheckpointError."""
    folder = Path(folder)
    config = read_config(folder)
    model_type = config.get("model_type")
    if model_type in JOINT_SPACE:
        policy = JOINT_SPACE[model_type].from_pretrained(folder)
        dims = {"obs": policy.obs_dim, "history": policy.spec.history.length, "command": policy.command_dim,
                "action": policy.action_dim}  # fmt: skip
        graph, outputs = policy, ("actions",)
    elif model_type == "code_policy":
        policy, action = load_with_hmp(folder)
        s = action.hmp.spec
        dims = {"obs": s.obs_dim, "history": s.history.length, "command": policy.dims["command"],
                "action": s.action_dim, "stages": s.rvq.stages, "codes": s.rvq.codes,
                "active_depth": policy.active_depth}  # fmt: skip
        graph, outputs = CodePolicyGraph(policy, action.hmp), ("actions", "codes")
    else:
        raise CheckpointError(
            f"{folder}: a {model_type!r} checkpoint is not a deployable policy (exportable: {', '.join(EXPORTABLE)})"
        )
    check_contract(config.get("contract"), dims["action"], str(folder / "config.json"))
    return Loaded(folder, config, graph.eval(), outputs, dims)


def check_contract(contract: object, action_dim: int, where: str) -> None:
    """Refuse a contract that lacks a key of ``deployment_contract`` or whose per-joint lists are not (action_dim,)."""
    template = deployment_contract("", 1.0)
    if not isinstance(contract, dict) or not contract:
        raise CheckpointError(f"{where}: no deployment contract (joint names, kp, kd, action scale, ...): not "
                              "exportable; checkpoints saved by `hmpzoo train` have one")  # fmt: skip
    missing = sorted(set(template) - set(contract))
    if missing:
        raise CheckpointError(f"{where}: the deployment contract lacks {', '.join(missing)}")
    for key in (k for k, v in template.items() if isinstance(v, list)):
        v = contract[key]
        if not isinstance(v, list) or len(v) != action_dim:
            raise CheckpointError(f"{where}: contract.{key} must list {action_dim} entries (one a joint)")
        if key != "joint_names" and not all(_finite(x) for x in v):
            raise CheckpointError(f"{where}: contract.{key} must hold finite numbers")
    if not _finite(contract["control_dt"]) or contract["control_dt"] <= 0:
        raise CheckpointError(f"{where}: contract.control_dt must be a positive number, got {contract['control_dt']!r}")


def _finite(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def example_inputs(dims: dict[str, int], batch: int, seed: int = 0) -> dict[str, Tensor]:
    """Random float32 observations: proprio (batch, obs), history (batch, H, obs), command (batch, C)."""
    g = torch.Generator().manual_seed(seed)
    shapes = {"proprio": (batch, dims["obs"]), "history": (batch, dims["history"], dims["obs"]),
              "command": (batch, dims["command"])}  # fmt: skip
    return {k: torch.randn(s, generator=g) for k, s in shapes.items()}


def metadata(loaded: Loaded, opset: int) -> dict[str, str]:
    """``metadata_props`` of the export (JSON strings), generated from the checkpoint's config.json."""
    from hmpzoo.zoo.refs import checkpoint_hashes

    d, config = loaded.dims, loaded.config
    outputs = {"actions": [BATCH, d["action"]]}
    export = {
        "format_version": EXPORT_FORMAT,
        "model_type": config["model_type"],
        "checkpoint_sha256": checkpoint_hashes(loaded.folder),
        "dims": d,
        "inputs": {
            "proprio": [BATCH, d["obs"]],
            "history": [BATCH, d["history"], d["obs"]],
            "command": [BATCH, d["command"]],
        },
        "outputs": outputs,
        "history_order": "oldest first: history[:, 0] = p_{t-H}, history[:, -1] = p_{t-1}",
        "joint_target": JOINT_TARGET,
        "normalization": "in the graph: feed raw observations",
        "opset": opset,
        "hmpzoo_version": __version__,
        "torch_version": torch.__version__,
    }
    if "stages" in d:
        outputs["codes"] = [BATCH, d["stages"]]
        export["codes"] = f"float32 code index per stage, -1 beyond active_depth {d['active_depth']}"
        export["hmp"] = config["hmp"]
    return {
        META_CONTRACT: json.dumps(config["contract"], sort_keys=True, allow_nan=False),
        META_EXPORT: json.dumps(export, sort_keys=True, allow_nan=False),
    }


def to_onnx(loaded: Loaded, opset: int = DEFAULT_OPSET):
    """The checked ``onnx.ModelProto`` (weights inside, dynamic batch, metadata set) of a loaded checkpoint."""
    if not MIN_OPSET <= opset <= MAX_OPSET:
        raise ExportError(f"opset {opset} is not supported (use {MIN_OPSET}..{MAX_OPSET}; default {DEFAULT_OPSET})")
    try:
        import onnx
        import onnxscript  # noqa: F401  (torch's exporter needs it)
    except ImportError as e:
        raise ExportError(f"ONNX export needs {e.name}: pip install 'hmpzoo[deploy]'") from None
    batch = torch.export.Dim(BATCH, min=1)
    example = example_inputs(loaded.dims, 2)
    try:
        with _quiet():
            program = torch.onnx.export(
                loaded.graph, tuple(example.values()), input_names=list(INPUTS), output_names=list(loaded.outputs),
                opset_version=opset, dynamo=True, external_data=False, verbose=False,
                dynamic_shapes=tuple({0: batch} for _ in INPUTS),
            )  # fmt: skip
    except Exception as e:  # the exporter's messages run to pages: keep the first line
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise ExportError(f"{loaded.folder}: torch.onnx.export failed: {first}") from e
    model = program.model_proto
    model.producer_name, model.producer_version = "hmpzoo", __version__
    model.doc_string = f"hmpzoo {loaded.config['model_type']}: {', '.join(INPUTS)} -> {', '.join(loaded.outputs)}"
    onnx.helper.set_model_props(model, metadata(loaded, opset))
    onnx.checker.check_model(model, full_check=True)
    return model


@contextlib.contextmanager
def _quiet():
    """Silence the exporter's progress lines, warnings and log records (the CLI prints one line)."""
    log = logging.getLogger("torch.onnx")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            yield
    finally:
        log.setLevel(level)


@dataclass
class Exported:
    path: Path
    size: int  # bytes
    sha256: str
    opset: int
    metadata: dict[str, str]
    max_abs_error: dict[str, float] | None  # by output, from ``check``; None when not checked


def export(
    folder: str | os.PathLike[str], out: str | os.PathLike[str], opset: int = DEFAULT_OPSET, check: bool = True
) -> Exported:
    """Export a policy folder (config.json + model.safetensors [+ hmp/]) to one ``.onnx`` file, written atomically.

    ``check``: first run the model with onnxruntime against the torch inference (``max_abs_error``, batches 1
    and 7) and write nothing, raising ExportError, if an output differs by more than ``CHECK_ATOL``.
    """
    loaded = load(folder)
    model = to_onnx(loaded, opset)
    data = model.SerializeToString()
    errors = max_abs_error(data, loaded.folder, dims=loaded.dims) if check else None
    bad = {k: v for k, v in (errors or {}).items() if not v <= CHECK_ATOL}
    if bad:
        worst = ", ".join(f"{k} by {v:.3g}" for k, v in bad.items())
        raise ExportError(f"{folder}: onnxruntime and torch disagree ({worst} > {CHECK_ATOL:g}); nothing written")
    path = atomic_write_bytes(out, data)
    meta = {p.key: p.value for p in model.metadata_props}
    return Exported(path, len(data), hashlib.sha256(data).hexdigest(), opset, meta, errors)


def read_metadata(path: str | os.PathLike[str]) -> dict[str, object]:
    """An exported file's metadata_props, each JSON value decoded."""
    import onnx

    model = onnx.load(str(path), load_external_data=False)
    return {p.key: json.loads(p.value) for p in model.metadata_props}


@torch.no_grad()
def torch_reference(folder: str | os.PathLike[str], inputs: dict[str, Tensor]) -> dict[str, np.ndarray]:
    """The torch inference of a policy folder, by the models' own methods (evaluation's path), as numpy arrays."""
    folder = Path(folder)
    model_type = read_config(folder).get("model_type")
    p, hist, c = (inputs[k] for k in INPUTS)
    if model_type in JOINT_SPACE:
        return {"actions": JOINT_SPACE[model_type].from_pretrained(folder)(p, hist, c).numpy()}
    policy, action = load_with_hmp(folder)
    eta = action.hmp.encode_history(hist)
    codes = policy.indices(p, eta, c)
    return {"actions": action.decode(codes, p, hist, eta=eta).numpy(), "codes": codes.numpy()}


def run_onnxruntime(model: str | os.PathLike[str] | bytes, inputs: dict[str, Tensor]) -> dict[str, np.ndarray]:
    """Run an exported model (a file, or its bytes) on CPU with onnxruntime: {output name: array}."""
    try:
        import onnxruntime as ort
    except ImportError:
        raise ExportError("checking the export needs onnxruntime: pip install 'hmpzoo[deploy]'") from None
    source = model if isinstance(model, bytes) else str(model)
    session = ort.InferenceSession(source, providers=["CPUExecutionProvider"])
    names = [o.name for o in session.get_outputs()]
    out = session.run(names, {k: v.numpy() for k, v in inputs.items()})
    return dict(zip(names, out, strict=True))


def max_abs_error(
    model: str | os.PathLike[str] | bytes,
    folder: str | os.PathLike[str],
    batches: tuple[int, ...] = (1, 7),
    seed: int = 0,
    dims: dict[str, int] | None = None,
) -> dict[str, float]:
    """{output name: max |onnxruntime - torch|} of an exported model (file or bytes) and its policy folder, over
    random observations (``example_inputs``) of each batch size.

    For a code policy, ``codes`` is 0 when every code agrees (else the actions are not comparable either).
    """
    dims = load(folder).dims if dims is None else dims
    worst: dict[str, float] = {}
    for i, n in enumerate(batches):
        inputs = example_inputs(dims, n, seed + i)
        want, got = torch_reference(folder, inputs), run_onnxruntime(model, inputs)
        for k, v in want.items():
            worst[k] = max(worst.get(k, 0.0), float(np.abs(got[k].astype(np.float64) - v).max()))
    return worst
