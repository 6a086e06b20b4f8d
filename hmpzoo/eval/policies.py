"""Policies an evaluation can run: built-in baselines that need no training, and checkpoints.

A policy maps the env's observation groups to actions of the env's action interface.
Built-ins act in joint space (target = q_nom + scale * a):

- `builtin:zero_action`: a = 0, a PD hold of the nominal ("knees bent") pose, i.e. standing
  still at the nominal pose.
- `builtin:hold_current`: targets follow the measured joint positions, so the PD loop only
  damps (the "let go" floor).

Neither balances the G1 for long (a PD hold topples in about 1 s): they show what the
tables look like and give every protocol a floor.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import torch
from tensordict import TensorDict
from torch import Tensor

from hmpzoo.assets import g1
from hmpzoo.cli.errors import UserError
from hmpzoo.models.expert import ExpertPolicy
from hmpzoo.zoo.checkpoint import read_config
from hmpzoo.zoo.refs import checkpoint_hashes, resolve


class Policy(Protocol):
    name: str
    checkpoints: dict[str, str]  # file -> sha256 of every weight file it read

    def reset(self, env_ids: Tensor) -> None: ...

    def act(self, obs: TensorDict) -> Tensor:
        """obs groups (N, ·) -> actions (N, A)."""


class ZeroAction:
    """a = 0: joint targets at the nominal pose."""

    name = "builtin:zero_action"
    checkpoints: dict[str, str] = {}

    def reset(self, env_ids: Tensor) -> None:
        pass

    def act(self, obs: TensorDict) -> Tensor:
        return torch.zeros(obs.batch_size[0], g1.NUM_JOINTS, device=obs.device)


class HoldCurrent:
    """Joint targets at the measured joint positions of this step: the PD loop only damps."""

    name = "builtin:hold_current"
    checkpoints: dict[str, str] = {}

    def reset(self, env_ids: Tensor) -> None:
        pass

    def act(self, obs: TensorDict) -> Tensor:
        q_offset = obs["proprio"][:, 6 : 6 + g1.NUM_JOINTS]  # q - q_nom, entries 6:35 of p_t
        return q_offset / torch.tensor(g1.ACTION_SCALE, device=q_offset.device)


BUILTIN: dict[str, type] = {"zero_action": ZeroAction, "hold_current": HoldCurrent}


class ExpertCheckpoint:
    """A deployed motion-imitation expert (`model_type: expert`): reads proprio, history and command."""

    def __init__(self, ref: str, folder: Path, device: torch.device | str) -> None:
        self.name = ref
        self.model = ExpertPolicy.from_pretrained(folder, device)
        self.checkpoints = {"policy/model.safetensors": checkpoint_hashes(folder)["model.safetensors"]}
        training = self.model.contract.get("training", {})
        self.dataset = f"{training.get('motions', 'unknown motion set')} (trained on)"

    def reset(self, env_ids: Tensor) -> None:
        pass

    def act(self, obs: TensorDict) -> Tensor:
        return self.model(obs["proprio"], obs["history"], obs["command"])


class HMPCheckpoint:
    """The distilled model of phase 2 (`model_type: hmp`): reference encoder + HMP on the tracking task.

    a = D(p, eta, sg(z_prop) + RVQ(E(p, eta, m) - z_prop)) with all M stages (`HMP.forward_train` in
    eval mode: nothing updates), the "distilled" side of the distillation-fidelity comparison. Reads
    proprio (N, 93), history (N, H, 93) and the tracking task's command (N, 64). `ablation`
    ("no_residual": y_hat = 0, "no_prop": z_prop = 0) runs the paper's ablations as policies.

    Its expert (for the codebook protocol) is the folder `expert/` beside the HMP folder, which
    distillation writes (runs/NAME/hmp and runs/NAME/expert); `load_expert` reads it and adds its
    weights to `checkpoints`.
    """

    def __init__(self, ref: str, folder: Path, device: torch.device | str, ablation: str = "none") -> None:
        from hmpzoo.models.hmp import HMP

        self.name, self.folder, self.device, self.ablation = ref, Path(folder), device, ablation
        self.model = HMP.from_pretrained(folder, device).eval()
        self.checkpoints = {"hmp/model.safetensors": checkpoint_hashes(folder)["model.safetensors"]}
        expert = self.expert_folder()
        self.dataset = "unknown motion set (no expert/ beside the HMP)"
        if expert is not None:
            training = read_config(expert).get("contract", {}).get("training", {})
            self.dataset = f"{training.get('motions', 'unknown motion set')} (expert trained on; HMP distilled on)"

    def expert_folder(self) -> Path | None:
        """The `expert/` checkpoint folder beside the HMP folder, or None."""
        d = self.folder.parent / "expert"
        return d if (d / "config.json").is_file() and (d / "model.safetensors").is_file() else None

    def load_expert(self) -> ExpertPolicy:
        """The expert this HMP was distilled from; UserError when the HMP folder has no `expert/` beside it."""
        d = self.expert_folder()
        if d is None:
            raise UserError(f"{self.name}: no expert beside the HMP ({self.folder.parent / 'expert'}); the codebook "
                            "protocol needs the run folder distillation writes (NAME/hmp + NAME/expert)")  # fmt: skip
        self.checkpoints["expert/model.safetensors"] = checkpoint_hashes(d)["model.safetensors"]
        return ExpertPolicy.from_pretrained(d, self.device)

    def reset(self, env_ids: Tensor) -> None:
        pass

    def act(self, obs: TensorDict) -> Tensor:
        m = obs["command"]
        if m.shape[-1] != self.model.spec.motion_dim:
            raise UserError(f"{self.name}: reference encoder + HMP needs the tracking task's motion command "
                            f"(N, {self.model.spec.motion_dim}), got {tuple(m.shape)}")  # fmt: skip
        return self.model.forward_train(obs["proprio"], obs["history"], m, ablation=self.ablation).action


class CodePolicyCheckpoint:
    """A deployed code policy (`model_type: code_policy`, phase 3) acting through its frozen HMP.

    indices = argmax F(p, eta, c) (N, M) with eta from the HMP's history encoder, then the joint action
    a = `HMPAction.decode` (N, 29) of the HMP copy in the policy folder's `hmp/` (sha256-checked on load).
    Reads proprio (N, 93), history (N, H, 93) and the task command (N, 3) of velocity, speed progression,
    navigation or recovery.
    """

    def __init__(self, ref: str, folder: Path, device: torch.device | str) -> None:
        from hmpzoo.models.code_policy import HMP_SUBFOLDER, load_with_hmp

        self.name = ref
        self.model, self.action = load_with_hmp(folder, device)
        self.checkpoints = {
            "policy/model.safetensors": checkpoint_hashes(folder)["model.safetensors"],
            f"policy/{HMP_SUBFOLDER}/model.safetensors": checkpoint_hashes(Path(folder) / HMP_SUBFOLDER)[
                "model.safetensors"
            ],
        }
        training = self.model.contract.get("training", {})
        self.dataset = (f"{training.get('task', 'unknown')} task (trained on), HMP "
                        f"{self.model.hmp_meta.get('source', 'unknown')}")  # fmt: skip

    def reset(self, env_ids: Tensor) -> None:
        pass

    def act(self, obs: TensorDict) -> Tensor:
        c, want = obs["command"], self.model.dims["command"]
        if c.shape[-1] != want:
            raise UserError(f"{self.name}: the code policy reads a task command (N, {want}), got {tuple(c.shape)}")
        p, hist = obs["proprio"], obs["history"]
        eta = self.action.hmp.encode_history(hist)
        return self.action.decode(self.model.indices(p, eta, c), p, hist, eta=eta)


class JointPolicyCheckpoint(ExpertCheckpoint):
    """The deployed joint-space baseline (`model_type: joint_policy`): a = MLP(p, H(history), c) (N, 29)."""

    def __init__(self, ref: str, folder: Path, device: torch.device | str) -> None:
        from hmpzoo.models.joint_policy import JointPolicy

        self.name = ref
        self.model = JointPolicy.from_pretrained(folder, device)
        self.checkpoints = {"policy/model.safetensors": checkpoint_hashes(folder)["model.safetensors"]}
        self.dataset = f"{self.model.contract.get('training', {}).get('task', 'unknown')} task (trained on)"


CHECKPOINT_POLICIES: dict[str, type] = {"expert": ExpertCheckpoint, "hmp": HMPCheckpoint}
CHECKPOINT_POLICIES.update({"code_policy": CodePolicyCheckpoint, "joint_policy": JointPolicyCheckpoint})


def load_policy(ref: str, device: torch.device | str = "cpu") -> Policy:
    """A policy from a reference: `builtin:NAME`, a zoo id, `hf://org/repo@<commit>/dir` or a local folder."""
    kind, _, name = ref.partition(":")
    if kind == "builtin":
        if name not in BUILTIN:
            raise UserError(f"unknown built-in policy {name!r} (known: {', '.join(BUILTIN)})")
        return BUILTIN[name]()
    folder = resolve(ref)
    model_type = read_config(folder).get("model_type")
    if model_type not in CHECKPOINT_POLICIES:
        raise UserError(
            f"{ref}: a {model_type!r} checkpoint is not a policy (policies: {', '.join(CHECKPOINT_POLICIES)})"
        )
    return CHECKPOINT_POLICIES[model_type](ref, folder, device)
