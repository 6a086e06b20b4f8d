"""Training specs: PPO settings and the `train` spec kind.

A train spec pairs a task with a policy:

- `task:` one of the task specs, chosen by its `name:` (tracking | velocity | navigation | recovery; the keys
  of `specs/tasks/*.yaml`, `kind: task` may be left out);
- `policy:` chosen by its `type:` —
  `expert` (the default when `type` is absent: the motion-imitation expert, tracking only),
  `code` (a code-selection policy over a frozen HMP named by `hmp:`, phase-3 tasks), or
  `joint` (the Gaussian joint-space baseline, phase-3 tasks).

A phase-3 spec may leave `policy:` out: it is then a base that other specs extend (`specs/train/velocity_base.yaml`
holds what the velocity, navigation and recovery runs share); `hmpzoo train` refuses to train it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Discriminator, Field, PositiveInt, Tag, model_validator

from hmpzoo.models.config import CodePolicySpec, ExpertSpec, JointPolicySpec
from hmpzoo.specs.base import Spec
from hmpzoo.specs.run import RunSpec
from hmpzoo.tasks.config import NavigationTaskSpec, RecoveryTaskSpec, TrackingTaskSpec, VelocityTaskSpec


class PPOSpec(Spec):
    """rsl-rl-lib PPO (mjlab's G1 tracking settings by default)."""

    num_steps_per_env: PositiveInt = 24
    num_learning_epochs: PositiveInt = 5
    num_mini_batches: PositiveInt = 4
    clip_param: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    value_loss_coef: float = 1.0
    entropy_coef: float = 0.005
    learning_rate: float = 1.0e-3
    max_grad_norm: float = 1.0
    use_clipped_value_loss: bool = True
    schedule: Literal["adaptive", "fixed"] = "adaptive"
    desired_kl: float = 0.01


class ExpertPolicySpec(ExpertSpec):
    """The motion-imitation expert (phase 1); `type: expert` may be left out."""

    type: Literal["expert"] = "expert"

    def expert_spec(self) -> ExpertSpec:
        return ExpertSpec.model_validate(self.model_dump(exclude={"type"}))


def _policy_type(v: Any) -> str:
    return v.get("type", "expert") if isinstance(v, dict) else getattr(v, "type", "expert")


PolicySpec = Annotated[
    Annotated[ExpertPolicySpec, Tag("expert")] | Annotated[CodePolicySpec, Tag("code")]
    | Annotated[JointPolicySpec, Tag("joint")],
    Discriminator(_policy_type),
]  # fmt: skip
# One field of both training kinds (train, distill): see `hmpzoo.train.ppo.warm_up`.
ResumeWarmupS = Annotated[
    float | None,
    Field(ge=0.0, description="env time a resumed chunk steps with its policy, learning nothing, before its first "
          "iteration (default: one episode length; 0: none)"),
]  # fmt: skip
TaskSpec = Annotated[
    TrackingTaskSpec | VelocityTaskSpec | NavigationTaskSpec | RecoveryTaskSpec, Field(discriminator="name")
]
PHASE3_TASKS = ("velocity", "navigation", "recovery")


class TrainEvalSpec(Spec):
    """Score the run's saved policy on a protocol every `interval` iterations (`hmpzoo.train.evaluation`)."""

    protocol: str = Field(..., description="a protocol name (specs/protocols/NAME.yaml) or a path")
    interval: PositiveInt = Field(..., description="iterations between evaluations; the policy is saved at each")


class TrainSpec(RunSpec):
    """A PPO training run: the expert on tracking, or a code / joint-space policy on a phase-3 task."""

    kind: Literal["train"] = "train"
    task: TaskSpec
    policy: PolicySpec = ExpertPolicySpec()
    algorithm: PPOSpec = PPOSpec()
    iterations: PositiveInt = Field(30_000, description="total PPO iterations (the paper: 30,000 for the expert)")
    save_interval: PositiveInt = Field(100, description="iterations between saves of the training state")
    out_dir: Path = Field(Path("runs"), description="runs are written to out_dir/name")
    resume_warmup_s: ResumeWarmupS = None
    evaluation: TrainEvalSpec | None = Field(None, description="a protocol scored during training (None: none)")

    @model_validator(mode="after")
    def _task_fits_policy(self) -> TrainSpec:
        if self.task.name == "tracking" and self.policy.type != "expert":
            raise ValueError(f"policy: a tracking task trains the expert (type: expert), not type: {self.policy.type}")
        if self.task.name != "tracking" and self.policy.type == "expert" and "policy" in self.model_fields_set:
            raise ValueError(f"policy: a {self.task.name} task is trained with type: code or type: joint, not expert")
        return self

    @property
    def is_base(self) -> bool:
        """A phase-3 spec without a `policy:` section: a base for other specs to extend, not trainable itself."""
        return self.task.name != "tracking" and self.policy.type == "expert"
