"""The HMP distillation objective (paper Sec. III-B) and the lambda_m schedule, as pure functions.

    L = lambda_a L_a + lambda_m L_m + lambda_r L_r + lambda_q L_q
    L_a = |a_hat - a_exp|^2,  L_m = |z_hat - z_prop|^2,
    L_r = mu_t (|z_prop_t - z_prop_{t-1}|^2 + |y_hat_t - y_hat_{t-1}|^2),  L_q from the RVQ.

Every squared norm is averaged over its dimensions and over the samples (an
MSE), as in `hmpzoo.models.rvq`; the paper's converged L_m = 1.3e-3 with
|y_hat| = 0.44 in 128 dimensions fits this reading. L_r is averaged over the
consecutive pairs (t-1, t) of the same episode: mu_t = 0 for the pair that
crosses a termination (done at t-1), and rollouts of T steps give T-1 pairs.

Inputs are sequences (T, N, .) from T consecutive steps of N envs (T = 2 for
"two consecutive steps"); `done` (T, N) is true where the episode ended at that
step, so the next step starts a new one.
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from hmpzoo.models.hmp import HMPTrainOutput
from hmpzoo.train.distill_config import DistillLossSpec


def magnitude_weight(iteration: int, spec: DistillLossSpec) -> float:
    """lambda_m at `iteration` (0-based): linear from magnitude_start to magnitude, then constant."""
    if spec.magnitude_anneal_iterations == 0:
        return spec.magnitude
    frac = min(max(iteration, 0) / spec.magnitude_anneal_iterations, 1.0)
    return spec.magnitude_start + (spec.magnitude - spec.magnitude_start) * frac


@dataclass
class DistillLosses:
    """The weighted total and each unweighted term (scalars), plus the lambda_m used."""

    total: Tensor
    action: Tensor  # L_a
    magnitude: Tensor  # L_m
    temporal: Tensor  # L_r
    commit: Tensor  # L_q
    lambda_m: float

    def as_floats(self) -> dict[str, float]:
        """For logging: loss/total, loss/action, ... and lambda_m."""
        terms = ("total", "action", "magnitude", "temporal", "commit")
        return {**{f"loss/{k}": float(getattr(self, k).detach()) for k in terms}, "lambda_m": self.lambda_m}


def temporal_loss(z_prop: Tensor, yhat: Tensor, done: Tensor) -> Tensor:
    """L_r over consecutive pairs of the same episode. z_prop, yhat: (T, N, d); done: (T, N) bool -> ()."""
    if z_prop.shape[0] < 2:
        return (z_prop.sum() + yhat.sum()) * 0.0
    mu = (~done[:-1].bool()).to(z_prop.dtype)  # (T-1, N): pair (t-1, t) counts unless done at t-1
    dz = (z_prop[1:] - z_prop[:-1]).pow(2).mean(-1)
    dy = (yhat[1:] - yhat[:-1]).pow(2).mean(-1)
    return (mu * (dz + dy)).sum() / mu.sum().clamp_min(1.0)


def distill_loss(
    action: Tensor,
    action_expert: Tensor,
    zhat: Tensor,
    z_prop: Tensor,
    yhat: Tensor,
    commit: Tensor,
    done: Tensor,
    *,
    iteration: int,
    spec: DistillLossSpec,
) -> DistillLosses:
    """The four terms and their weighted sum.

    action, action_expert: (T, N, A); zhat, z_prop, yhat: (T, N, d); commit: () the RVQ's
    L_q over the same T*N samples; done: (T, N) bool; iteration: for the lambda_m schedule.
    """
    if action.shape != action_expert.shape:
        raise ValueError(f"action {tuple(action.shape)} and expert action {tuple(action_expert.shape)} differ")
    if done.shape != action.shape[:2]:
        raise ValueError(f"done must be (T, N) = {tuple(action.shape[:2])}, got {tuple(done.shape)}")
    la = (action - action_expert).pow(2).mean()
    lm = (zhat - z_prop).pow(2).mean()
    lr = temporal_loss(z_prop, yhat, done)
    lam_m = magnitude_weight(iteration, spec)
    total = spec.action * la + lam_m * lm + spec.temporal * lr + spec.commit * commit
    return DistillLosses(total=total, action=la, magnitude=lm, temporal=lr, commit=commit, lambda_m=lam_m)


def distill_loss_from_output(
    out: HMPTrainOutput, action_expert: Tensor, done: Tensor, *, iteration: int, spec: DistillLossSpec
) -> DistillLosses:
    """`distill_loss` for an HMP forward over T*N samples flattened time-major (t * N + n).

    action_expert: (T, N, A); done: (T, N).
    """
    if done.ndim != 2 or done.numel() != out.action.shape[0]:
        raise ValueError(f"done must be (T, N) with T * N = {out.action.shape[0]} samples, got {tuple(done.shape)}")
    T, N = done.shape
    seq = lambda x: x.reshape(T, N, *x.shape[1:])  # noqa: E731
    return distill_loss(
        seq(out.action),
        action_expert,
        seq(out.zhat),
        seq(out.z_prop),
        seq(out.yhat),
        out.rvq.commit_loss,
        done,
        iteration=iteration,
        spec=spec,
    )
