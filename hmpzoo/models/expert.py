"""The motion-imitation expert's actor, as an rsl-rl model.

a = Dec(Enc(p̄, η, m̄)),  η = H([p̄_{t-H}..p̄_{t-1}]),  p̄, m̄ normalized with running statistics.
The encoder maps (p, η, m) to a latent of `latent_dim`; the decoder maps it to the 29 joint
actions (means of rsl-rl's Gaussian; its std is a learned scalar per joint).
"""

from __future__ import annotations

import torch
from rsl_rl.modules import EmpiricalNormalization
from tensordict import TensorDict
from torch import Tensor, nn

from hmpzoo.assets import g1
from hmpzoo.models.config import ExpertSpec
from hmpzoo.models.group_actor import GroupActor
from hmpzoo.models.history import HistoryEncoder, mlp


class ExpertActor(GroupActor):
    """rsl-rl actor over observation groups `proprio` (N, 93), `history` (N, H, 93), `command` (N, 64)."""

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        spec: dict | None = None,
        activation: str = "elu",
        obs_normalization: bool = True,
        distribution_cfg: dict | None = None,
    ) -> None:
        s = ExpertSpec.model_validate(spec or {})
        self.p_dim, self.c_dim, self.eta_dim = obs["proprio"].shape[-1], obs["command"].shape[-1], s.history.out_dim
        hidden = (*s.encoder_dims, s.latent_dim, *s.decoder_dims)
        super().__init__(obs, obs_groups, obs_set, output_dim, hidden, activation, False, distribution_cfg)
        self.obs_normalization = obs_normalization
        self.history_encoder = HistoryEncoder(self.p_dim, s.history)
        self.p_normalizer = EmpiricalNormalization(self.p_dim)
        self.m_normalizer = EmpiricalNormalization(self.c_dim)

    def get_latent(self, obs: TensorDict, masks: Tensor | None = None, hidden_state=None) -> Tensor:
        """(N, 93 + 128 + 64): normalized p_t, η_t, normalized m_t."""
        p = self.p_normalizer(obs["proprio"])
        eta = self.history_encoder(self.p_normalizer(obs["history"]))
        return torch.cat((p, eta, self.m_normalizer(obs["command"])), -1)

    def update_normalization(self, obs: TensorDict) -> None:
        if self.obs_normalization:
            self.p_normalizer.update(obs["proprio"])
            self.m_normalizer.update(obs["command"])


def deployment_contract(robot_hash: str, control_dt: float) -> dict:
    """What a controller must reproduce to run the policy: joints, gains, action map, rates."""
    return {
        "robot": "unitree_g1_29dof",
        "robot_hash": robot_hash,
        "joint_names": list(g1.JOINT_NAMES),
        "nominal_joint_pos": list(g1.NOMINAL_JOINT_POS),
        "action_scale": list(g1.ACTION_SCALE),
        "kp": list(g1.KP),
        "kd": list(g1.KD),
        "effort_limit": list(g1.EFFORT_LIMIT),
        "control_dt": control_dt,
        "action": "joint target = nominal_joint_pos + action_scale * action",
        "observation": "p_t (93) = [base ang vel (base frame), projected gravity, q - q_nom, qdot, a_prev]",
    }


class ExpertPolicy(nn.Module):
    """The deployed expert: a = Dec(Enc([p̄, H(p̄_hist), m̄])), mean action, no training code needed.

    p (N, 93), history (N, H, 93) oldest first, m (N, 64) -> a (N, 29).
    Normalization is (x - mean) / (std + 0.01), with the statistics frozen at export.
    """

    EPS = 1e-2
    MODEL_TYPE, FORMAT_VERSION, LABEL = "expert", 1, "expert"  # config.json identity; subclasses override

    def __init__(self, spec: ExpertSpec, obs_dim: int = 93, command_dim: int = 64, action_dim: int = 29) -> None:
        super().__init__()
        self.spec, self.obs_dim, self.command_dim, self.action_dim = spec, obs_dim, command_dim, action_dim
        self.history_encoder = HistoryEncoder(obs_dim, spec.history)
        hidden = (*spec.encoder_dims, spec.latent_dim, *spec.decoder_dims)
        self.mlp = mlp(obs_dim + spec.history.out_dim + command_dim, hidden, action_dim)
        for name, dim in (("p", obs_dim), ("m", command_dim)):
            self.register_buffer(f"{name}_mean", torch.zeros(dim))
            self.register_buffer(f"{name}_std", torch.ones(dim))
        self.contract: dict = {}

    def forward(self, p: Tensor, history: Tensor, m: Tensor) -> Tensor:
        pn = (p - self.p_mean) / (self.p_std + self.EPS)
        hn = (history - self.p_mean) / (self.p_std + self.EPS)
        mn = (m - self.m_mean) / (self.m_std + self.EPS)
        return self.mlp(torch.cat((pn, self.history_encoder(hn), mn), -1))

    @classmethod
    def from_actor(cls, actor: ExpertActor, spec: ExpertSpec, contract: dict) -> ExpertPolicy:
        """Copy the trained rsl-rl actor's weights and normalizer statistics."""
        policy = cls(spec, actor.p_dim, actor.c_dim, actor.distribution.output_dim)
        policy.history_encoder.load_state_dict(actor.history_encoder.state_dict())
        policy.mlp.load_state_dict(actor.mlp.state_dict())
        with torch.no_grad():
            policy.p_mean.copy_(actor.p_normalizer._mean.reshape(-1))
            policy.p_std.copy_(actor.p_normalizer._std.reshape(-1))
            policy.m_mean.copy_(actor.m_normalizer._mean.reshape(-1))
            policy.m_std.copy_(actor.m_normalizer._std.reshape(-1))
        policy.contract = contract
        return policy.eval()

    def config(self) -> dict:
        return {
            "model_type": self.MODEL_TYPE,
            "format_version": self.FORMAT_VERSION,
            "spec": self.spec.model_dump(mode="json"),
            "dims": {"obs": self.obs_dim, "command": self.command_dim, "action": self.action_dim},
            "contract": self.contract,
        }

    @classmethod
    def from_config(cls, config: dict) -> ExpertPolicy:
        from hmpzoo.zoo.checkpoint import CheckpointError

        if config.get("model_type") != cls.MODEL_TYPE or config.get("format_version") != cls.FORMAT_VERSION:
            raise CheckpointError(
                f"not an hmpzoo {cls.LABEL} v{cls.FORMAT_VERSION} (model_type {config.get('model_type')!r}, "
                f"format_version {config.get('format_version')!r})"
            )
        d = config["dims"]
        policy = cls(ExpertSpec.model_validate(config["spec"]), d["obs"], d["command"], d["action"])
        policy.contract = config.get("contract", {})
        return policy

    def save_pretrained(self, directory) -> dict[str, str]:
        from hmpzoo.zoo.checkpoint import save_module

        return save_module(directory, self, self.config())

    @classmethod
    def from_pretrained(cls, directory, device: str | torch.device = "cpu") -> ExpertPolicy:
        from hmpzoo.zoo.checkpoint import load_module

        return load_module(cls, directory, device).eval()
