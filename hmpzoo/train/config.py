"""Training specs: PPO settings and the `train` spec kind."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, PositiveInt

from hmpzoo.models.expert import ExpertSpec
from hmpzoo.specs.base import Spec
from hmpzoo.specs.run import RunSpec
from hmpzoo.tasks.tracking import TrackingTaskSpec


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


class TrainSpec(RunSpec):
    """A PPO training run of the motion-imitation expert."""

    kind: Literal["train"] = "train"
    task: TrackingTaskSpec
    policy: ExpertSpec = ExpertSpec()
    algorithm: PPOSpec = PPOSpec()
    iterations: PositiveInt = Field(30_000, description="total PPO iterations (the paper: 30,000)")
    save_interval: PositiveInt = Field(100, description="iterations between saves of the training state")
    out_dir: Path = Field(Path("runs"), description="runs are written to out_dir/name")
