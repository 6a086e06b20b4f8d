"""Multi-categorical action distribution for code-selection policies, usable by rsl-rl-lib's PPO.

A task policy F(p, eta, c) picks one code index per residual stage: M stages x K codes (the paper: 8 x 1024). The
actor MLP outputs ``(N, M*K)`` which rsl-rl's ``MLP`` unflattens to logits ``(N, M, K)`` because
``input_dim == [M, K]``. Actions are the chosen indices as float32 ``(N, M)``: rsl-rl's ``RolloutStorage`` allocates
its action buffer with ``torch.zeros`` (float32), and float32 holds every integer below 2**24 exactly, so indices
round-trip bit for bit (bfloat16 would not: it is exact only up to 256, which is why ``sample`` always returns float32).

Active depth ``M_act`` (``active_depth``): only stages ``0 .. M_act-1`` are sampled. Stages beyond it hold the sentinel
``MASKED_INDEX = -1`` in every action (training sample, ``mean``, deterministic and exported output), and contribute 0
to log-prob, entropy and KL; their logits get no gradient. -1 is not a code: the action interface must use only the
first ``M_act`` columns, and a consumer that forgets to mask fails loudly (``F.one_hot`` / ``F.embedding`` raise on
-1) instead of silently picking code 0.

Rollout memory (what ``params`` returns is what rsl-rl stores per step and hands back as ``old_distribution_params``;
the storage allocates it as float32 ``(T, N, *p.shape)`` whatever dtype ``params`` has). PPO's loss needs only the
stored log-prob of the taken action; the old distribution is used for one thing, the KL(old || new) that drives the
adaptive learning rate. Three choices (``stored_params``), for T steps, N envs, M stages, K codes:

- ``"logits_fp32"``: 4 T N M K bytes (3.22 GB at T=24, N=4096, M=8, K=1024); KL exact.
- ``"log_softmax_fp16"``: 2 T N M K bytes (1.61 GB); KL exact up to the fp16 rounding of the log-probs.
- ``"log_prob"`` (default): 4 T N bytes (0.39 MB); KL an unbiased sampled estimate.

Measured peak of a PPO iteration at that size (buffer + transient, CPU, extrapolated from N = 16..64; see the
benchmark): about 8.8, 7.2 and 2.3 GB respectively (0.2 GB between runs).

- ``"log_softmax_fp16"`` stores the log-softmax (bounded to [-1e4, 0], so no fp16 overflow, unlike raw logits) in
  float16, two values bit-packed into each float32 element (``Tensor.view(torch.float32)``) so rsl-rl's float32
  buffer holds them without conversion; copies and gathers move the bits unchanged. fp16's ulp at log p ~ -7 is 4e-3,
  the KL error it causes is ~1e-4, small against PPO's ``desired_kl = 0.01``. bfloat16 would be 8x coarser.
- ``"log_prob"`` (default) stores only log pi_old(a) of the taken action a (4 bytes a step and env) and estimates
  KL(old || new) with Schulman's k3 estimator ``(r - 1) - log r``, ``r = pi_new(a) / pi_old(a)``: the stored actions
  are samples of pi_old, so its mini-batch mean is an unbiased, non-negative estimate of the joint KL (= sum of the
  stage KLs), computed from the log-probs PPO evaluates anyway (CleanRL's ``approx_kl``). Its standard error over a
  mini-batch of 24,576 samples is small against ``desired_kl``; single-sample values are noisy. It relies on rsl-rl
  calling ``log_prob(actions)`` before reading ``params`` (true in ``PPO.act`` and ``PPO.update``); ``params`` raises
  otherwise rather than return a stale value.

Peak memory beyond the rollout buffer (measured in ``tests/benchmarks/test_rollout_memory.py``): per rollout step the
logits and softmax of ``(N, M, K)``; per mini-batch the logits, softmax and their gradients of ``(B, M, K)``, plus, for
the two exact modes, the gathered old parameters and the float32 KL temporaries. Log-prob and entropy are
``torch.autograd.Function`` s that save only the logits (alive anyway) and rebuild the softmax in backward, which
cut the update's measured transient at N = 4096 from 4.9 to 2.3 GB (``"log_prob"`` mode); more mini-batches cut it
further (it scales with the mini-batch size T N / num_mini_batches).
"""

from __future__ import annotations

import torch
import torch.nn as nn
from rsl_rl.modules.distribution import Distribution

from hmpzoo.models.config import StoredParams

MASKED_INDEX = -1
"""Action value of the stages beyond the active depth (not a code index)."""


_LOGP_FLOOR = -1.0e4  # log-probs below this are stored as this (p < e^-10000 is 0 in float32 anyway)


class MultiCategoricalDistribution(Distribution):
    """M independent categorical distributions over K codes, one per residual stage, with an active depth.

    Shapes (leading batch dims ``...`` are usually ``(N,)``): MLP output / logits ``(..., M, K)``; actions
    ``(..., M)`` float32 code indices (``MASKED_INDEX`` beyond ``active_depth``); ``log_prob``, ``entropy`` and
    ``kl_divergence`` ``(...,)`` summed over the active stages; ``mean`` and ``std`` ``(..., M)``.
    """

    def __init__(
        self,
        output_dim: int,
        num_codes: int,
        active_depth: int | None = None,
        stored_params: StoredParams = "log_prob",
        init_logit_scale: float = 0.01,
    ) -> None:
        """Args:
        output_dim: M, the number of stages (rsl-rl passes ``env.num_actions``).
        num_codes: K, codes per stage.
        active_depth: M_act in [1, M]; ``None`` means M. Settable later (``dist.active_depth = 3``).
        stored_params: what the rollout storage keeps for the KL (module docstring: memory trade-off).
        init_logit_scale: factor applied to the last layer's weights at init (bias zeroed), so that the initial
            policy is near uniform (entropy near M_act ln K).
        """
        super().__init__(output_dim)
        if output_dim < 1 or num_codes < 2:
            raise ValueError(f"need at least 1 stage and 2 codes, got M={output_dim}, K={num_codes}")
        if stored_params not in ("log_prob", "log_softmax_fp16", "logits_fp32"):
            raise ValueError(
                f"stored_params={stored_params!r}: expected 'log_prob', 'log_softmax_fp16' or 'logits_fp32'"
            )
        self.num_stages = output_dim
        self.num_codes = num_codes
        self.stored_params = stored_params
        self.init_logit_scale = init_logit_scale
        self._active_depth = output_dim
        self.active_depth = output_dim if active_depth is None else active_depth
        # Populated by update(): all-stage logits (..., M, K), and for the active stages their view and logsumexp.
        self._all_logits: torch.Tensor | None = None
        self._logits: torch.Tensor | None = None
        self._lse: torch.Tensor | None = None
        self._last_log_prob: torch.Tensor | None = None

    # ------------------------------------------------------------------ configuration
    @property
    def active_depth(self) -> int:
        """M_act: number of leading stages that are sampled; later stages are masked."""
        return self._active_depth

    @active_depth.setter
    def active_depth(self, value: int) -> None:
        if not 1 <= int(value) <= self.num_stages:
            raise ValueError(f"active_depth={value}: must be in [1, {self.num_stages}] (the number of stages)")
        self._active_depth = int(value)

    @property
    def input_dim(self) -> list[int]:
        """``[M, K]``: the MLP's output is unflattened to logits ``(..., M, K)``."""
        return [self.num_stages, self.num_codes]

    def init_mlp_weights(self, mlp: nn.Module) -> None:
        """Scale the last ``nn.Linear`` of ``mlp`` by ``init_logit_scale`` and zero its bias (near-uniform start)."""
        last = [m for m in mlp.modules() if isinstance(m, nn.Linear)][-1]
        with torch.no_grad():
            last.weight.mul_(self.init_logit_scale)
            last.bias.zero_()

    # ------------------------------------------------------------------ state
    def update(self, mlp_output: torch.Tensor) -> None:
        """Set the distribution from logits ``(..., M, K)`` (computed in float32, also under autocast)."""
        if tuple(mlp_output.shape[-2:]) != (self.num_stages, self.num_codes):
            raise ValueError(
                f"expected logits (..., {self.num_stages}, {self.num_codes}), got {tuple(mlp_output.shape)}"
            )
        self._all_logits = mlp_output.float()
        self._logits = self._all_logits[..., : self.active_depth, :]
        with torch.no_grad():  # a constant for the autograd functions below, which give the full gradient
            self._lse = torch.logsumexp(self._logits, dim=-1)
        self._last_log_prob = None

    def _require(self) -> torch.Tensor:
        if self._logits is None:
            raise RuntimeError("MultiCategoricalDistribution: call update(mlp_output) first")
        return self._logits

    def _with_sentinel(self, active_idx: torch.Tensor) -> torch.Tensor:
        """``(..., M_act)`` integer indices -> ``(..., M)`` float32 with ``MASKED_INDEX`` beyond M_act."""
        out = torch.full(
            (*active_idx.shape[:-1], self.num_stages),
            float(MASKED_INDEX),
            dtype=torch.float32,
            device=active_idx.device,
        )
        out[..., : self.active_depth] = active_idx.to(torch.float32)
        return out

    # ------------------------------------------------------------------ sampling and outputs
    def sample(self) -> torch.Tensor:
        """One code a stage from the active stages: ``(..., M)`` float32 indices, ``MASKED_INDEX`` beyond M_act."""
        with torch.no_grad():
            probs = torch.exp(self._require() - self._lse.unsqueeze(-1))  # not kept: freed after sampling
        idx = torch.multinomial(probs.reshape(-1, self.num_codes), 1).reshape(probs.shape[:-1])
        return self._with_sentinel(idx)

    def deterministic_output(self, mlp_output: torch.Tensor) -> torch.Tensor:
        """Argmax a stage of logits ``(..., M, K)``: ``(..., M)`` float32, ``MASKED_INDEX`` beyond M_act."""
        return self._with_sentinel(mlp_output[..., : self.active_depth, :].argmax(dim=-1))

    def as_deterministic_output_module(self) -> nn.Module:
        """TorchScript- and ONNX-exportable argmax module with the current active depth baked in."""
        return _MultiCategoricalArgmax(self.num_stages, self.active_depth)

    @property
    def mean(self) -> torch.Tensor:
        """The mode (codes are unordered: no mean exists): argmax indices ``(..., M)``, as the deterministic output."""
        return self._with_sentinel(self._require().argmax(dim=-1))

    @property
    def std(self) -> torch.Tensor:
        """Spread a stage: perplexity exp(H_m), the effective number of codes in [1, K], ``(..., M)``.

        Masked stages are deterministic (always the sentinel), so their perplexity is 1. rsl-rl logs the mean of this
        as "Mean action std": it starts near K and falls as the policy commits to codes.
        """
        with torch.no_grad():
            h = self._stage_entropy()
        out = torch.ones((*h.shape[:-1], self.num_stages), dtype=h.dtype, device=h.device)
        out[..., : self.active_depth] = torch.exp(h)
        return out

    def _stage_entropy(self) -> torch.Tensor:
        """Entropy H_m of the active stages, ``(..., M_act)``."""
        return _CategoricalEntropy.apply(self._require(), self._lse)

    @property
    def entropy(self) -> torch.Tensor:
        """Entropy summed over the active stages, ``(...,)``; at most M_act ln K."""
        return self._stage_entropy().sum(dim=-1)

    def log_prob(self, outputs: torch.Tensor) -> torch.Tensor:
        """log pi(a) summed over the active stages for actions ``(..., M)``; columns beyond M_act are ignored."""
        logits = self._require()
        idx = outputs[..., : self.active_depth].round().long().unsqueeze(-1)
        log_prob = _CategoricalLogProb.apply(logits, self._lse, idx).sum(dim=-1)
        self._last_log_prob = log_prob
        return log_prob

    # ------------------------------------------------------------------ KL and stored parameters
    @property
    def params(self) -> tuple[torch.Tensor, ...]:
        """What the rollout stores for the KL (detached), by ``stored_params``.

        - ``"log_prob"``: ``(log pi(a),)`` of shape ``(...,)`` from the last ``log_prob`` call after ``update``.
        - ``"log_softmax_fp16"``: ``(packed,)`` of shape ``(..., ceil(M K / 2))`` float32 holding fp16 log-probs.
        - ``"logits_fp32"``: ``(logits,)`` of shape ``(..., M, K)``.
        """
        self._require()
        if self.stored_params == "log_prob":
            if self._last_log_prob is None:
                raise RuntimeError(
                    "MultiCategoricalDistribution(stored_params='log_prob'): params needs log_prob(actions) to be "
                    "called after update() (rsl-rl's PPO.act and PPO.update do); for a caller that reads params "
                    "first, use stored_params='log_softmax_fp16'"
                )
            return (self._last_log_prob.detach(),)
        logits = self._all_logits.detach()  # type: ignore[union-attr]
        if self.stored_params == "logits_fp32":
            return (logits,)
        return (_pack_fp16(torch.log_softmax(logits, dim=-1)),)

    def kl_divergence(self, old_params: tuple[torch.Tensor, ...], new_params: tuple[torch.Tensor, ...]) -> torch.Tensor:
        """KL(old || new) summed over the active stages, ``(...,)``, from two ``params`` tuples."""
        (old,), (new,) = old_params, new_params
        if self.stored_params == "log_prob":
            log_ratio = new.float() - old.float()
            return torch.expm1(log_ratio) - log_ratio
        if self.stored_params == "logits_fp32":
            old_logp, new_logp = (p.float()[..., : self.active_depth, :] for p in (old, new))
        else:
            old_logp, new_logp = (
                _unpack_fp16(p, self.num_stages, self.num_codes)[..., : self.active_depth, :] for p in (old, new)
            )
        old_logp = torch.log_softmax(old_logp, dim=-1)  # renormalise (fp16 rounding) so that KL >= 0 holds
        new_logp = torch.log_softmax(new_logp, dim=-1)
        return (old_logp.exp() * (old_logp - new_logp)).sum(dim=-1).sum(dim=-1)

    def stored_bytes_per_step(self, num_envs: int) -> int:
        """Bytes rsl-rl's storage keeps per rollout step for ``params`` (float32 buffer), for ``num_envs`` envs."""
        if self.stored_params == "log_prob":
            per_env = 1
        elif self.stored_params == "logits_fp32":
            per_env = self.num_stages * self.num_codes
        else:
            per_env = (self.num_stages * self.num_codes + 1) // 2
        return 4 * per_env * num_envs


class _CategoricalLogProb(torch.autograd.Function):
    """log p(a) = l_a - lse(l) per stage, ``(..., M, K), (..., M), (..., M, 1) -> (..., M)``.

    Autograd would keep softmax-sized temporaries for ``logsumexp``'s backward and the gather's scatter; this saves
    only references and builds the gradient ``onehot(a) - softmax(l)`` in one ``(..., M, K)`` buffer.
    """

    @staticmethod
    def forward(ctx, logits: torch.Tensor, lse: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(logits, lse, idx)
        return logits.gather(-1, idx).squeeze(-1) - lse

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None, None]:
        logits, lse, idx = ctx.saved_tensors
        g = grad.unsqueeze(-1)
        out = (logits - lse.unsqueeze(-1)).exp_().mul_(-g)
        out.scatter_add_(-1, idx, g.to(out.dtype))
        return out, None, None


class _CategoricalEntropy(torch.autograd.Function):
    """H = -sum_k p_k log p_k per stage, ``(..., M, K), (..., M) -> (..., M)``, with dH/dl_k = -p_k (log p_k + H).

    Keeps no softmax for backward (recomputed there): one ``(..., M, K)`` tensor less held through the mini-batch's
    forward and backward than autograd through ``softmax``.
    """

    @staticmethod
    def forward(ctx, logits: torch.Tensor, lse: torch.Tensor) -> torch.Tensor:
        with torch.autocast(device_type=logits.device.type, enabled=False):
            probs = torch.exp(logits - lse.unsqueeze(-1))
            entropy = lse - (probs.unsqueeze(-2) @ logits.unsqueeze(-1)).squeeze(-1).squeeze(-1)
        ctx.save_for_backward(logits, lse, entropy)
        return entropy

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        logits, lse, entropy = ctx.saved_tensors
        log_probs = logits - lse.unsqueeze(-1)
        probs = log_probs.exp()
        out = log_probs.add_(entropy.unsqueeze(-1)).mul_(probs).mul_(-grad.unsqueeze(-1))
        return out, None


def _pack_fp16(logp: torch.Tensor) -> torch.Tensor:
    """Log-probs ``(..., M, K)`` -> float32 ``(..., ceil(M K / 2))`` whose bits are the fp16 values, two per element.

    Values are clamped to [-1e4, 0]: finite fp16, and the high half of an element is never inf/NaN, so the float32
    element is never NaN.
    """
    flat = logp.clamp(_LOGP_FLOOR, 0.0).to(torch.float16).reshape(*logp.shape[:-2], -1)
    if flat.shape[-1] % 2:
        flat = torch.nn.functional.pad(flat, (0, 1))
    return flat.contiguous().view(torch.float32)


def _unpack_fp16(packed: torch.Tensor, num_stages: int, num_codes: int) -> torch.Tensor:
    """Inverse of ``_pack_fp16``: ``(..., ceil(M K / 2))`` float32 -> ``(..., M, K)`` float32 log-probs."""
    flat = packed.contiguous().view(torch.float16)[..., : num_stages * num_codes]
    return flat.reshape(*packed.shape[:-1], num_stages, num_codes).float()


class _MultiCategoricalArgmax(nn.Module):
    """Exportable deterministic output: logits ``(..., M, K)`` -> float32 indices ``(..., M)``, -1 beyond M_act."""

    def __init__(self, num_stages: int, active_depth: int) -> None:
        super().__init__()
        self.masked_index = MASKED_INDEX  # an attribute, not a global, for TorchScript
        self.register_buffer("stage_active", torch.arange(num_stages) < active_depth, persistent=False)

    def forward(self, mlp_output: torch.Tensor) -> torch.Tensor:
        idx = torch.argmax(mlp_output, dim=-1)
        masked = torch.full_like(idx, self.masked_index)
        return torch.where(self.stage_active, idx, masked).to(torch.float32)
