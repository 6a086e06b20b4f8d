"""Evaluation metrics: pure torch functions, one definition each, units in their names.

Conventions shared by every function here:

- Time-major batches: `(T, N, ...)` is T control steps of N rollouts; a single
  step `(N, ...)` is treated as T = 1.
- `valid: (T, N) bool` marks the steps that count (by default all). The
  velocity protocols pass `valid_until_fall(fallen)`: the steps before a
  rollout's first fall.
- Functions named `*_mm`, `*_rad`, `*_mps`, ... reduce time and keep rollouts:
  they return one value a rollout, `(N,)`, the mean over that rollout's valid
  steps (NaN for a rollout without one). Aggregation over rollouts (means,
  bootstrap CIs) happens in `hmpzoo.eval.results` from the per-rollout rows.
- Quaternions are w x y z; `_w` is the world frame, `_b` the base frame.

The fall and upright definitions (`is_fallen`, `is_upright`) are the only
ones in hmpzoo; every protocol, task and report uses them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from hmpzoo.assets.g1 import ANCHOR_BODY, FALL_TILT_RAD, NOMINAL_BASE_HEIGHT, TRACKED_BODIES
from hmpzoo.utils import quat

# Upright: torso tilt below 30 deg AND pelvis above 0.5 m (about 2/3 of the
# nominal 0.76 m standing height). Between "upright" and "fallen" (tilt 30-70
# deg, or low and crouched) a robot is neither: a fall ends only once the robot
# is upright again, so kneeling or sitting after a fall is not a recovery.
UPRIGHT_TILT_RAD = math.radians(30.0)
UPRIGHT_MIN_BASE_HEIGHT_M = 0.5
assert UPRIGHT_MIN_BASE_HEIGHT_M < NOMINAL_BASE_HEIGHT


class MetricError(ValueError):
    """Inputs a metric cannot score (unknown or untracked body, mismatched shapes)."""


# --------------------------------------------------------------------------- helpers


def _as_time_major(x: Tensor, event_dims: int) -> Tensor:
    """(N, *E) -> (1, N, *E); (T, N, *E) unchanged."""
    if x.dim() == event_dims + 1:
        return x.unsqueeze(0)
    if x.dim() == event_dims + 2:
        return x
    raise MetricError(f"expected a tensor of {event_dims + 1} or {event_dims + 2} dims, got shape {tuple(x.shape)}")


def masked_time_mean(x: Tensor, valid: Tensor | None = None) -> Tensor:
    """Mean over the valid steps of each rollout. x: (T, N) or (N,), valid: same shape bool -> (N,).

    NaN for a rollout with no valid step. Invalid steps may hold NaN or inf; they never leak. The sum runs in
    float64, so a rollout's mean does not depend on how many rollouts share the batch (the order in which a
    float32 sum adds up differs with the batch's width; a sharded evaluation must give the same numbers).
    """
    x = _as_time_major(x, 0)
    if valid is None:
        valid = torch.ones_like(x, dtype=torch.bool)
    valid = _as_time_major(valid.to(torch.bool), 0)
    if valid.shape != x.shape:
        raise MetricError(f"valid mask has shape {tuple(valid.shape)}, values have {tuple(x.shape)}")
    count = valid.sum(0)
    total = torch.where(valid, x, torch.zeros((), dtype=x.dtype, device=x.device)).sum(0, dtype=torch.float64)
    mean = (total / count.clamp_min(1)).to(x.dtype)
    return torch.where(count > 0, mean, torch.full_like(mean, float("nan")))


def body_indices(
    body_names: Sequence[str],
    tracked: Sequence[str] = TRACKED_BODIES,
    bodies: Sequence[str] | None = None,
) -> list[int]:
    """Indices into `body_names` of the bodies to score (default: all tracked ones).

    Raises MetricError for a requested body that is not in `tracked`, or a tracked
    body that is missing from `body_names` (index by name, never by position).
    """
    names = list(body_names)
    if len(set(names)) != len(names):
        raise MetricError("body_names has duplicates")
    chosen = list(tracked) if bodies is None else list(bodies)
    for b in chosen:
        if b not in tracked:
            raise MetricError(f"body {b!r} is not tracked (tracked: {', '.join(tracked)})")
        if b not in names:
            raise MetricError(f"tracked body {b!r} is not among the {len(names)} bodies given")
    if not chosen:
        raise MetricError("no bodies to score")
    return [names.index(b) for b in chosen]


def _check_bodies(x: Tensor, body_names: Sequence[str], what: str) -> None:
    if x.shape[-2] != len(body_names):
        raise MetricError(f"{what} has {x.shape[-2]} bodies, body_names has {len(body_names)}")


# --------------------------------------------------------------------------- tracking fidelity


def reference_in_robot_frame(
    ref_body_pos_w: Tensor,
    ref_body_quat_w: Tensor,
    robot_body_pos_w: Tensor,
    robot_body_quat_w: Tensor,
    body_names: Sequence[str],
    anchor: str = ANCHOR_BODY,
) -> tuple[Tensor, Tensor]:
    """The reference re-anchored on the robot, as the tracking reward sees it (mjlab's convention).

    The reference is moved so that its anchor (torso) lies above the robot's
    anchor in x, y (keeping the reference height) and shares its heading:

        d_pos = (robot_anchor.x, robot_anchor.y, ref_anchor.z)
        d_rot = yaw(robot_anchor_quat * ref_anchor_quat^-1)
        pos'  = d_pos + d_rot (ref_pos - ref_anchor_pos),   quat' = d_rot * ref_quat

    Score body errors against this, not against the raw world-frame reference,
    or a drift of the whole body counts as an error of every limb.

    ref_body_pos_w, robot_body_pos_w: (..., B, 3) world, m; ref_body_quat_w,
    robot_body_quat_w: (..., B, 4) w x y z; body_names: B names ->
    (pos (..., B, 3), quat (..., B, 4)) world frame.
    """
    for t, what in ((ref_body_pos_w, "ref_body_pos_w"), (robot_body_pos_w, "robot_body_pos_w")):
        _check_bodies(t, body_names, what)
    if anchor not in body_names:
        raise MetricError(f"anchor body {anchor!r} is not among the bodies given")
    i = list(body_names).index(anchor)
    ref_anchor_pos, ref_anchor_quat = ref_body_pos_w[..., i : i + 1, :], ref_body_quat_w[..., i : i + 1, :]
    rob_anchor_pos, rob_anchor_quat = robot_body_pos_w[..., i : i + 1, :], robot_body_quat_w[..., i : i + 1, :]
    d_pos = torch.cat([rob_anchor_pos[..., :2], ref_anchor_pos[..., 2:]], dim=-1)
    d_rot = quat.yaw_quat(quat.multiply(rob_anchor_quat, quat.conjugate(ref_anchor_quat)))
    d_rot = d_rot.expand_as(ref_body_quat_w)
    pos = d_pos + quat.rotate(d_rot, ref_body_pos_w - ref_anchor_pos)
    return pos, quat.multiply(d_rot, ref_body_quat_w)


def body_pos_error_mm(
    body_pos_w: Tensor,
    ref_body_pos_w: Tensor,
    body_names: Sequence[str],
    tracked: Sequence[str] = TRACKED_BODIES,
    valid: Tensor | None = None,
    bodies: Sequence[str] | None = None,
) -> Tensor:
    """Mean Euclidean body position error over the tracked bodies, in mm, per rollout.

    error_t = mean_b ||p_b - p_ref_b|| (b over `bodies`, default all of `tracked`),
    then the mean over valid steps.
    body_pos_w, ref_body_pos_w: (T, N, B, 3) or (N, B, 3), m, same frame (see
    `reference_in_robot_frame`); body_names: the B names; valid: (T, N) -> (N,) mm.
    """
    if body_pos_w.shape != ref_body_pos_w.shape:
        raise MetricError(f"shapes differ: {tuple(body_pos_w.shape)} vs {tuple(ref_body_pos_w.shape)}")
    _check_bodies(body_pos_w, body_names, "body_pos_w")
    idx = body_indices(body_names, tracked, bodies)
    err = (body_pos_w[..., idx, :] - ref_body_pos_w[..., idx, :]).norm(dim=-1).mean(-1)
    return 1000.0 * masked_time_mean(err, valid)


def quat_geodesic_rad(q: Tensor, q_ref: Tensor) -> Tensor:
    """Angle of the rotation between two orientations, rad in [0, pi]. (..., 4) w x y z -> (...).

    2 atan2(|v|, |w|) of q_ref^-1 q: accurate near zero (unlike acos) and the
    same for q and -q.
    """
    d = quat.multiply(quat.conjugate(q_ref), q)
    return 2.0 * torch.atan2(d[..., 1:].norm(dim=-1), d[..., 0].abs())


def body_orient_error_rad(
    body_quat_w: Tensor,
    ref_body_quat_w: Tensor,
    body_names: Sequence[str],
    tracked: Sequence[str] = TRACKED_BODIES,
    valid: Tensor | None = None,
    bodies: Sequence[str] | None = None,
) -> Tensor:
    """Mean geodesic orientation error over the tracked bodies, rad, per rollout.

    error_t = mean_b angle(q_ref_b^-1 q_b), then the mean over valid steps.
    body_quat_w, ref_body_quat_w: (T, N, B, 4) or (N, B, 4), w x y z; valid: (T, N) -> (N,) rad.
    """
    if body_quat_w.shape != ref_body_quat_w.shape:
        raise MetricError(f"shapes differ: {tuple(body_quat_w.shape)} vs {tuple(ref_body_quat_w.shape)}")
    _check_bodies(body_quat_w, body_names, "body_quat_w")
    idx = body_indices(body_names, tracked, bodies)
    err = quat_geodesic_rad(body_quat_w[..., idx, :], ref_body_quat_w[..., idx, :]).mean(-1)
    return masked_time_mean(err, valid)


def joint_pos_error_rad(joint_pos: Tensor, ref_joint_pos: Tensor, valid: Tensor | None = None) -> Tensor:
    """L2 norm of the joint position error over all joints, rad, per rollout.

    error_t = ||q - q_ref||_2 over the 29 joints (a norm, not a per-joint mean:
    the paper's 0.71 rad with a 62 mm body error is only plausible as a norm,
    about 0.13 rad RMS a joint; mjlab logs the same `error_joint_pos`), then the
    mean over valid steps. joint_pos, ref_joint_pos: (T, N, J) or (N, J), rad -> (N,) rad.
    """
    if joint_pos.shape != ref_joint_pos.shape:
        raise MetricError(f"shapes differ: {tuple(joint_pos.shape)} vs {tuple(ref_joint_pos.shape)}")
    return masked_time_mean((joint_pos - ref_joint_pos).norm(dim=-1), valid)


def action_norm(actions: Tensor, valid: Tensor | None = None) -> Tensor:
    """L2 norm of the policy action (29 joint actions, before scaling), per rollout.

    actions: (T, N, A) or (N, A), dimensionless policy output; valid: (T, N) -> (N,).
    """
    return masked_time_mean(actions.norm(dim=-1), valid)


def action_rate(actions: Tensor, valid: Tensor | None = None) -> Tensor:
    """L2 norm of the action change ||a_t - a_{t-1}|| a control step, per rollout.

    Counts step t only when t and t-1 are both valid (so a reset between them
    does not count). actions: (T, N, A), T >= 2; valid: (T, N) -> (N,), NaN
    where no valid pair exists.
    """
    if actions.dim() != 3 or actions.shape[0] < 2:
        raise MetricError(f"action_rate needs (T >= 2, N, A) actions, got shape {tuple(actions.shape)}")
    rate = (actions[1:] - actions[:-1]).norm(dim=-1)
    if valid is None:
        return masked_time_mean(rate)
    if valid.shape != actions.shape[:2]:
        raise MetricError(f"valid mask has shape {tuple(valid.shape)}, expected {tuple(actions.shape[:2])}")
    return masked_time_mean(rate, valid[1:] & valid[:-1])


# --------------------------------------------------------------------------- velocity tracking


def lin_vel_rmse_mps(command: Tensor, lin_vel_b: Tensor, valid: Tensor | None = None) -> Tensor:
    """Planar linear velocity tracking RMSE, m/s, per rollout.

    sqrt(mean_t [(vx - vx*)^2 + (vy - vy*)^2]) over valid steps: the RMS of the
    length of the planar error vector. command: (T, N, >=2) with [vx*, vy*, ...]
    and lin_vel_b: (T, N, >=2) achieved [vx, vy, ...], both base frame (yaw-aligned),
    m/s; valid: (T, N) -> (N,).
    """
    err2 = ((lin_vel_b[..., :2] - command[..., :2]) ** 2).sum(-1)
    return masked_time_mean(err2, valid).sqrt()


def ang_vel_rmse_radps(command_wz: Tensor, yaw_rate: Tensor, valid: Tensor | None = None) -> Tensor:
    """Yaw rate tracking RMSE, rad/s, per rollout: sqrt(mean_t (wz - wz*)^2) over valid steps.

    command_wz, yaw_rate: (T, N) rad/s (base z, equal to world z when upright); valid: (T, N) -> (N,).
    """
    if command_wz.shape != yaw_rate.shape:
        raise MetricError(f"shapes differ: {tuple(command_wz.shape)} vs {tuple(yaw_rate.shape)}")
    return masked_time_mean((yaw_rate - command_wz) ** 2, valid).sqrt()


def speed_along_heading_mps(lin_vel_w: Tensor, heading_rad: Tensor | float) -> Tensor:
    """Forward speed along a fixed world heading, m/s (negative when moving backwards).

    lin_vel_w: (..., >=2) world frame m/s; heading_rad: scalar or (...) -> (...).
    """
    h = torch.as_tensor(heading_rad, dtype=lin_vel_w.dtype, device=lin_vel_w.device)
    return lin_vel_w[..., 0] * torch.cos(h) + lin_vel_w[..., 1] * torch.sin(h)


# --------------------------------------------------------------------------- falls and being upright


def tilt_rad(projected_gravity_b: Tensor | None = None, quat_w: Tensor | None = None) -> Tensor:
    """Angle between a body's z axis and the world vertical, rad in [0, pi].

    From the projected gravity (gravity direction in the body frame, (..., 3),
    upright = (0, 0, -1)) or from the body orientation (..., 4) w x y z; give
    exactly one. -> (...).
    """
    if (projected_gravity_b is None) == (quat_w is None):
        raise MetricError("give exactly one of projected_gravity_b, quat_w")
    if quat_w is not None:
        projected_gravity_b = quat.projected_gravity(quat.normalize(quat_w))
    g = projected_gravity_b
    # atan2(|g_xy|, -g_z): accurate at small and large angles, scale-free
    return torch.atan2(g[..., :2].norm(dim=-1), -g[..., 2])


def is_fallen(
    torso_tilt_rad: Tensor,
    base_height_m: Tensor | None = None,
    min_base_height_m: float | None = None,
) -> Tensor:
    """THE fall definition: torso tilt over 70 deg from vertical (`FALL_TILT_RAD`).

    Optionally also fallen when the base (pelvis) is below `min_base_height_m`
    (off by default: the paper and the authors' evaluation use tilt alone).
    torso_tilt_rad: (...) from `tilt_rad` of the torso; base_height_m: (...) m -> (...) bool.
    """
    fallen = torso_tilt_rad > FALL_TILT_RAD
    if min_base_height_m is not None:
        if base_height_m is None:
            raise MetricError("min_base_height_m needs base_height_m")
        fallen = fallen | (base_height_m < min_base_height_m)
    return fallen


def is_upright(torso_tilt_rad: Tensor, base_height_m: Tensor) -> Tensor:
    """THE upright definition: torso tilt < 30 deg AND base (pelvis) height > 0.5 m.

    Stricter than "not fallen" (see `UPRIGHT_TILT_RAD`, `UPRIGHT_MIN_BASE_HEIGHT_M`):
    a recovery ends when the robot stands again. (...), (...) m -> (...) bool.
    """
    return (torso_tilt_rad < UPRIGHT_TILT_RAD) & (base_height_m > UPRIGHT_MIN_BASE_HEIGHT_M)


def valid_until_fall(fallen: Tensor) -> Tensor:
    """Steps before each rollout's first fall. fallen: (T, N) bool -> (T, N) bool."""
    return torch.cumprod((~fallen.to(torch.bool)).to(torch.int32), dim=0).to(torch.bool)


def first_fall_step(fallen: Tensor) -> Tensor:
    """Index of each rollout's first fallen step, -1 if it never fell. (T, N) bool -> (N,) long."""
    fallen = fallen.to(torch.bool)
    first = fallen.to(torch.int8).argmax(0)
    return torch.where(fallen.any(0), first, torch.full_like(first, -1))


def fall_rate_pct(fell: Tensor) -> float:
    """Share of rollouts that fell at least once, percent. fell: (N,) bool -> float."""
    if fell.numel() == 0:
        raise MetricError("fall_rate_pct of no rollouts")
    return 100.0 * fell.to(torch.float64).mean().item()


# --------------------------------------------------------------------------- recovery


@dataclass(frozen=True)
class FallEvents:
    """Falls and recoveries found in a batch of rollouts (E events; all tensors (E,)).

    A fall starts at the first fallen step after the robot was (or started)
    not-fallen, and ends at the first later step at which it is upright.
    """

    env: Tensor  # long: rollout index
    fall_step: Tensor  # long: first fallen step
    upright_step: Tensor  # long: first upright step after it, -1 if none
    recovery_time_s: Tensor  # float: (upright_step - fall_step) * dt, NaN if never upright
    recovered: Tensor  # bool: upright again within the recovery window
    censored: Tensor  # bool: not recovered, and the window runs past the end of the rollout

    def __len__(self) -> int:
        return int(self.env.numel())


def fall_events(fallen: Tensor, upright: Tensor, dt_s: float, window_s: float) -> FallEvents:
    """Every fall of every rollout and whether (and how fast) the robot stood up again.

    fallen, upright: (T, N) bool (from `is_fallen` and `is_upright`); dt_s: control
    step in s; window_s: a fall counts as recovered if the robot is upright within
    this many seconds of its start. Events whose window is cut by the end of the
    rollout without a recovery are `censored` and left out of `recovery_rate_pct`.
    """
    fallen, upright = fallen.to(torch.bool), upright.to(torch.bool)
    if fallen.shape != upright.shape or fallen.dim() != 2:
        raise MetricError(f"fallen and upright must both be (T, N), got {tuple(fallen.shape)}, {tuple(upright.shape)}")
    T, N = fallen.shape
    down = torch.zeros(N, dtype=torch.bool, device=fallen.device)
    onset = torch.full((N,), -1, dtype=torch.long, device=fallen.device)
    envs, starts, ends = [], [], []
    for t in range(T):
        rec = down & upright[t] & ~fallen[t]
        if rec.any():
            ids = rec.nonzero().squeeze(-1)
            envs.append(ids)
            starts.append(onset[ids])
            ends.append(torch.full_like(ids, t))
            down &= ~rec
        new = fallen[t] & ~down
        onset = torch.where(new, torch.full_like(onset, t), onset)
        down |= new
    ids = down.nonzero().squeeze(-1)
    envs.append(ids)
    starts.append(onset[ids])
    ends.append(torch.full_like(ids, -1))
    env, start, end = torch.cat(envs), torch.cat(starts), torch.cat(ends)
    order = torch.argsort(env * (T + 1) + start)
    env, start, end = env[order], start[order], end[order]
    time = (end - start).to(torch.float64) * dt_s
    time = torch.where(end >= 0, time, torch.full_like(time, float("nan")))
    recovered = (end >= 0) & (time <= window_s + 1e-9)
    censored = ~recovered & ((T - start).to(torch.float64) * dt_s < window_s - 1e-9)
    return FallEvents(env, start, end, time, recovered, censored)


def recovery_rate_pct(events: FallEvents) -> float:
    """Share of falls recovered within the window, percent, censored falls left out; NaN without falls."""
    counted = ~events.censored
    n = int(counted.sum())
    return float("nan") if n == 0 else 100.0 * float(events.recovered[counted].sum()) / n


def recovery_time_s(events: FallEvents) -> Tensor:
    """Time back upright of each fall recovered within the window, s. -> (R,)."""
    return events.recovery_time_s[events.recovered]


# --------------------------------------------------------------------------- navigation


def goal_reached(base_pos_w: Tensor, goal_w: Tensor, radius_m: float) -> Tensor:
    """Whether the base is within `radius_m` of the goal in the ground plane.

    base_pos_w: (..., >=2) m; goal_w: (..., 2) m, world frame -> (...) bool.
    """
    return (base_pos_w[..., :2] - goal_w[..., :2]).norm(dim=-1) <= radius_m


def seconds_per_goal(reached: Tensor, dt_s: float) -> Tensor:
    """Mean time a goal: time at which the last goal was reached / goals reached, s, per rollout.

    reached: (T, N) bool, True at the step each goal is reached (one step a
    goal; the next goal appears then); dt_s: control step -> (N,), NaN with no goal reached.
    """
    reached = reached.to(torch.bool)
    T = reached.shape[0]
    n = reached.sum(0)
    steps = torch.arange(1, T + 1, device=reached.device).unsqueeze(-1)
    last = torch.where(reached, steps, torch.zeros_like(steps)).amax(0)
    out = last.to(torch.float64) * dt_s / n.clamp_min(1).to(torch.float64)
    return torch.where(n > 0, out, torch.full_like(out, float("nan")))


def mean_speed_mps(lin_vel_w: Tensor, valid: Tensor | None = None) -> Tensor:
    """Mean planar speed |v_xy|, m/s, per rollout over valid steps. lin_vel_w: (T, N, >=2) -> (N,)."""
    return masked_time_mean(lin_vel_w[..., :2].norm(dim=-1), valid)


# --------------------------------------------------------------------------- codebook


def code_perplexity(indices: Tensor, num_codes: int, valid: Tensor | None = None) -> Tensor:
    """Perplexity exp(H) of the code usage of each RVQ stage (1 to num_codes; uniform use = num_codes).

    H = -sum_k p_k ln p_k, p the histogram of chosen codes pooled over all valid
    steps and rollouts. indices: (..., M) long in [0, num_codes); valid: (...) bool -> (M,).
    """
    idx = indices.reshape(-1, indices.shape[-1])
    if valid is not None:
        idx = idx[valid.reshape(-1).to(torch.bool)]
    if idx.numel() == 0:
        raise MetricError("code_perplexity of no steps")
    if int(idx.min()) < 0 or int(idx.max()) >= num_codes:
        raise MetricError(f"code indices outside [0, {num_codes})")
    M = idx.shape[-1]
    offset = torch.arange(M, device=idx.device) * num_codes
    counts = torch.bincount((idx + offset).reshape(-1), minlength=M * num_codes).reshape(M, num_codes)
    p = counts.to(torch.float64) / counts.sum(-1, keepdim=True)
    h = -torch.where(p > 0, p * p.log(), torch.zeros_like(p)).sum(-1)
    return h.exp()


def code_usage(indices: Tensor, num_codes: int) -> Tensor:
    """Share of each stage's codes chosen at least once. indices: (..., M) long -> (M,) in [0, 1]."""
    idx = indices.reshape(-1, indices.shape[-1])
    M = idx.shape[-1]
    offset = torch.arange(M, device=idx.device) * num_codes
    counts = torch.bincount((idx + offset).reshape(-1), minlength=M * num_codes).reshape(M, num_codes)
    return (counts > 0).to(torch.float64).mean(-1)
