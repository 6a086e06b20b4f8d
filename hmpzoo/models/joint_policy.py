"""The joint-space baseline of phase 3: a Gaussian PPO policy acting on joint targets directly (no HMP).

    eta = H(p̄_{t-H} .. p̄_{t-1})     its own history encoder, trained with the policy (no prior)
    a   = MLP([p̄, eta, c̄])  (N, 29)  mean of rsl-rl's Gaussian (a learned scalar std per joint)
    target = q_nom + action_scale * a

The same network as the expert's actor (``hmpzoo.models.expert.ExpertActor``) with the task command c
(velocity or goal, (N, 3)) in place of the motion command m; trained on the task's reward from scratch.
This is the comparison people ask for first: the usual way to learn the task, at the same settings.

Export: ``JointPolicy`` (``model_type: joint_policy``) = ``ExpertPolicy``'s format and forward
(p (N, 93), history (N, H, 93), c (N, C) -> a (N, 29)) under its own model type.
"""

from __future__ import annotations

from hmpzoo.models.expert import ExpertPolicy


class JointPolicy(ExpertPolicy):
    """The deployed joint-space baseline: a = MLP([p̄, H(p̄_hist), c̄]), mean action. Shapes as ``ExpertPolicy``."""

    MODEL_TYPE, FORMAT_VERSION, LABEL = "joint_policy", 1, "joint policy"
