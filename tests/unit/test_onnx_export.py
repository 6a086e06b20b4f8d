"""ONNX export: onnxruntime reproduces evaluation's torch inference for every policy type (batch 1 and 7), the
metadata is the checkpoint's deployment contract, and broken checkpoints are refused before anything is written."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file
from tensordict import TensorDict

pytest.importorskip("onnx")
pytest.importorskip("onnxscript")
ort = pytest.importorskip("onnxruntime")

from hmpzoo.cli.deploy import app  # noqa: E402
from hmpzoo.cli.errors import run_guarded  # noqa: E402
from hmpzoo.deploy import onnx as deploy  # noqa: E402
from hmpzoo.eval.policies import load_policy  # noqa: E402
from hmpzoo.models.code_policy import CodePolicy  # noqa: E402
from hmpzoo.models.config import ExpertSpec, HistoryEncoderSpec, HMPSpec, JointPolicySpec, RVQSpec  # noqa: E402
from hmpzoo.models.expert import ExpertPolicy, deployment_contract  # noqa: E402
from hmpzoo.models.hmp import HMP  # noqa: E402
from hmpzoo.models.joint_policy import JointPolicy  # noqa: E402
from hmpzoo.zoo.checkpoint import CheckpointError  # noqa: E402
from hmpzoo.zoo.refs import checkpoint_hashes  # noqa: E402

HIST = HistoryEncoderSpec(channels=(8,), out_dim=12)
M, K, DEPTH = 4, 16, 3
KINDS = ("expert", "joint_policy", "code_policy")


def _contract(task: str) -> dict:
    c = deployment_contract("0123abcd" * 8, 0.02)
    c["training"] = {"spec": f"tiny_{task}", "task": task, "policy": task, "iteration": 7, "num_envs": 4}
    return c


def _randomize(module: torch.nn.Module) -> None:
    """Weights and normaliser statistics other than the initial ones, so that the normalisers matter."""
    with torch.no_grad():
        for name, t in module.state_dict().items():
            if name.endswith("_std"):
                t.uniform_(0.5, 2.0)
            elif t.ndim >= 2:  # weights: unit-scale activations
                t.normal_(0, 1.0 / math.sqrt(t[0].numel()))
            else:  # biases, means
                t.normal_(0, 0.3)


def _hmp_dir(root: Path) -> Path:
    torch.manual_seed(1)
    spec = HMPSpec(latent_dim=16, history=HIST, ref_hidden=(32,), prop_hidden=(32,), decoder_hidden=(32, 24),
                   rvq=RVQSpec(stages=M, codes=K, dim=16))  # fmt: skip
    hmp = HMP(spec)
    with torch.no_grad():
        hmp.rvq.embed.normal_()
        hmp.obs_norm.mean.normal_()
        hmp.obs_norm.var.uniform_(0.5, 2.0)
    hmp.save_pretrained(root / "hmp_src")
    return root / "hmp_src"


def _save(kind: str, root: Path) -> Path:
    """A tiny policy of `kind` with random weights, saved as `hmpzoo train` saves it: root/kind."""
    torch.manual_seed(0)
    folder = root / kind
    if kind == "expert":
        policy = ExpertPolicy(ExpertSpec(history=HIST, encoder_dims=(32,), latent_dim=16, decoder_dims=(24,)))
    elif kind == "joint_policy":
        policy = JointPolicy(JointPolicySpec(history=HIST, hidden_dims=(32, 16)).expert_spec(), command_dim=3)
    else:
        dims = {"obs": 93, "eta": HIST.out_dim, "command": 3, "stages": M, "codes": K}
        policy = CodePolicy((32, 24), dims, DEPTH)
        policy.hmp_meta = {"source": "tests/hmp_src", "estimator": "rotation"}
    _randomize(policy)
    policy.contract = _contract(kind)
    if kind == "code_policy":
        policy.save_pretrained(folder, _hmp_dir(root))
    else:
        policy.save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> dict[str, tuple[Path, Path, deploy.Exported]]:
    """kind -> (policy folder, .onnx file, export result), one export of each kind for the module."""
    out = {}
    for kind in KINDS:
        root = tmp_path_factory.mktemp(kind)
        folder = _save(kind, root)
        r = deploy.export(folder, root / "out" / f"{kind}.onnx", check=False)
        out[kind] = (folder, r.path, r)
    return out


def _obs(batch: int, command_dim: int, seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    p, hist = torch.randn(batch, 93, generator=g) * 2 + 0.5, torch.randn(batch, 10, 93, generator=g)
    return {"proprio": p, "history": hist, "command": torch.randn(batch, command_dim, generator=g) * 3}


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("batch", [1, 7])
def test_onnxruntime_matches_evaluation_inference(exported, kind: str, batch: int) -> None:
    folder, path, _ = exported[kind]
    obs = _obs(batch, 64 if kind == "expert" else 3, seed=batch)
    policy = load_policy(str(folder))  # evaluation's own loader and act()
    with torch.no_grad():
        want = policy.act(TensorDict(obs, batch_size=[batch])).numpy()
    got = deploy.run_onnxruntime(path, obs)  # onnxruntime's CPU provider
    assert got["actions"].shape == (batch, 29) and got["actions"].dtype == np.float32
    err = float(np.abs(got["actions"] - want).max())
    print(f"{kind} batch {batch}: max |onnxruntime - torch| = {err:.2e}")
    np.testing.assert_allclose(got["actions"], want, rtol=0, atol=1e-5)
    if kind == "code_policy":
        with torch.no_grad():
            p, h, c = obs["proprio"], obs["history"], obs["command"]
            codes = policy.model.indices(p, policy.action.hmp.encode_history(h), c).numpy()
        np.testing.assert_array_equal(got["codes"], codes)
        assert (got["codes"][:, DEPTH:] == -1).all() and got["codes"][:, :DEPTH].min() >= 0
        if batch > 1:
            assert len(set(got["codes"][:, 0].tolist())) > 1  # the codes depend on the observation


@pytest.mark.parametrize("kind", KINDS)
def test_graph_interface(exported, kind: str) -> None:
    _, path, _ = exported[kind]
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    c = 64 if kind == "expert" else 3
    assert {i.name: i.shape for i in session.get_inputs()} == {
        "proprio": ["batch", 93], "history": ["batch", 10, 93], "command": ["batch", c]}  # fmt: skip
    outputs = {o.name: o.shape for o in session.get_outputs()}
    assert outputs == ({"actions": ["batch", 29], "codes": ["batch", M]} if kind == "code_policy"
                       else {"actions": ["batch", 29]})  # fmt: skip
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]  # one file: no external weights


@pytest.mark.parametrize("kind", KINDS)
def test_metadata_is_the_checkpoints_contract(exported, kind: str) -> None:
    folder, path, r = exported[kind]
    config = json.loads((folder / "config.json").read_text())
    meta = deploy.read_metadata(path)
    assert set(meta) == {deploy.META_CONTRACT, deploy.META_EXPORT}
    assert meta[deploy.META_CONTRACT] == config["contract"]
    contract = meta[deploy.META_CONTRACT]
    assert contract["joint_names"][0] == "left_hip_pitch_joint" and len(contract["kp"]) == 29
    assert contract["control_dt"] == 0.02 and contract["training"]["task"] == kind
    info = meta[deploy.META_EXPORT]
    assert info["model_type"] == kind and info["checkpoint_sha256"] == checkpoint_hashes(folder)
    assert info["joint_target"] == "joint target = nominal_joint_pos + action_scale * actions"
    assert info["opset"] == deploy.DEFAULT_OPSET == r.opset
    assert {k: json.loads(v) for k, v in r.metadata.items()} == meta
    if kind == "code_policy":
        assert info["hmp"]["sha256"] == checkpoint_hashes(folder / "hmp") and info["dims"]["active_depth"] == DEPTH


def test_export_check_and_cli_line(exported, tmp_path: Path, capsys) -> None:
    folder, _, _ = exported["code_policy"]
    r = deploy.export(folder, tmp_path / "a.onnx", check=True)
    assert r.max_abs_error is not None and r.max_abs_error["codes"] == 0 and r.max_abs_error["actions"] < 1e-5
    assert run_guarded(app, ["onnx", str(folder), "--out", str(tmp_path / "b.onnx"), "--opset", "20"]) == 0
    line = capsys.readouterr().out.strip()
    assert "\n" not in line and str(tmp_path / "b.onnx") in line and "sha256 " in line and "opset 20" in line
    assert deploy.read_metadata(tmp_path / "b.onnx")[deploy.META_EXPORT]["opset"] == 20


def _refused(folder: Path, tmp_path: Path, capsys, match: str) -> None:
    out = tmp_path / "refused.onnx"
    with pytest.raises((CheckpointError, deploy.ExportError), match=match):
        deploy.export(folder, out)
    assert run_guarded(app, ["onnx", str(folder), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err
    assert not out.exists()


def test_non_finite_weights_refused(tmp_path: Path, capsys) -> None:
    folder = _save("expert", tmp_path)
    tensors = load_file(folder / "model.safetensors")
    tensors["p_std"][3] = float("nan")
    save_file(tensors, folder / "model.safetensors", metadata={"format": "pt"})
    _refused(folder, tmp_path, capsys, "NaN or Inf")


def test_missing_or_bad_contract_refused(tmp_path: Path, capsys) -> None:
    folder = _save("joint_policy", tmp_path)
    config = json.loads((folder / "config.json").read_text())
    config["contract"]["kp"] = config["contract"]["kp"][:-1]
    (folder / "config.json").write_text(json.dumps(config))
    _refused(folder, tmp_path, capsys, "contract.kp must list 29")
    del config["contract"]["kd"]
    (folder / "config.json").write_text(json.dumps(config))
    _refused(folder, tmp_path, capsys, "lacks kd")
    config["contract"] = {}
    (folder / "config.json").write_text(json.dumps(config))
    _refused(folder, tmp_path, capsys, "no deployment contract")


def test_code_policy_with_another_hmp_refused(tmp_path: Path, capsys) -> None:
    folder = _save("code_policy", tmp_path)
    weights = load_file(folder / "hmp/model.safetensors")
    weights["rvq.embed"] = weights["rvq.embed"] + 1.0
    save_file(weights, folder / "hmp/model.safetensors", metadata={"format": "pt"})
    _refused(folder, tmp_path, capsys, "is not the HMP this policy was trained with")


def test_other_checkpoints_and_opsets_refused(tmp_path: Path, capsys) -> None:
    _refused(_hmp_dir(tmp_path), tmp_path, capsys, "not a deployable policy")
    folder = _save("expert", tmp_path)
    with pytest.raises(deploy.ExportError, match="opset 17 is not supported"):
        deploy.export(folder, tmp_path / "x.onnx", opset=17)
    assert run_guarded(app, ["onnx", str(tmp_path / "nothing"), "--out", str(tmp_path / "x.onnx")]) == 2
    assert "error: " in capsys.readouterr().err


def test_failed_check_writes_nothing(exported, tmp_path: Path, monkeypatch) -> None:
    folder, _, _ = exported["expert"]
    out = tmp_path / "kept.onnx"
    out.write_bytes(b"the previous export")
    reference = deploy.torch_reference
    monkeypatch.setattr(deploy, "torch_reference", lambda f, x: {"actions": reference(f, x)["actions"] + 1e-3})
    with pytest.raises(deploy.ExportError, match="onnxruntime and torch disagree"):
        deploy.export(folder, out)
    assert out.read_bytes() == b"the previous export"
