"""Residual vector quantizer: M stages of K codes in d dims, EMA codebooks, quantizer dropout.

Stage m quantizes the residual left by stages 1..m-1 (r^(1) = y,
r^(m+1) = r^(m) - e^(m)); y_hat = sum of the chosen codes of the active stages.

- Codebooks are buffers, never parameters: no loss gradient reaches them. In
  training mode each active stage updates its codebook by exponential moving
  averages of the residuals assigned to each code (decay from the spec):
      c_k <- decay c_k + (1 - decay) n_k,      s_k <- decay s_k + (1 - decay) sum_{i: k_i = k} r_i,
      e_k =  s_k / c~_k,  c~_k = (c_k + eps) / (sum_j c_j + K eps) * sum_j c_j   (Laplace smoothing).
- Initialisation: the first time a stage is used in training, its K codes are
  set to K residuals of that batch drawn at random (c_k = 1, s_k = e_k).
- Dead codes: after each EMA update, a code whose EMA cluster size c_k has
  fallen below `dead_code_threshold` (in assignments per update; 0 disables the
  rule) is re-initialised from a random residual of the current batch at that
  stage (drawn with replacement), with c_k = 1, s_k = e_k. A revived code that is never chosen decays back
  below the threshold after ln(1/threshold)/(1 - decay) updates (230 at the defaults).
- Quantizer dropout: one M' ~ U{1..M} per training forward; stages > M' are
  skipped (their indices are -1, they get no EMA update). Evaluation uses all M.
- Several ranks (`synchronized`, set by distillation under torchrun): the sampled M' is rank 0's;
  the counts n_k and residual sums of each update are summed over the ranks before the EMA step
  (so perplexity and usage are those of the global batch); codes (re)initialised from residuals,
  at a stage's first use or as dead-code refills, are rank 0's. The codebooks stay identical.
- Gradient estimator per stage: the rotation trick (Fifty et al. 2025) or the
  straight-through estimator; both leave the forward value equal to the code.
- Commitment loss L_q = beta / M' * sum_{m <= M'} mean_batch mean_dims (r^(m) - sg(e^(m)))^2.
  We average over dimensions (an MSE), as for every term of the distillation
  loss: with the paper's ||y_hat|| = 0.44 in 128 dims, its L_m = 1.3e-3 matches
  0.44^2 / 128, not 0.44^2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from hmpzoo import distributed
from hmpzoo.models.config import RVQSpec


def _rotation_geometry(u: Tensor, e: Tensor, eps: float) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Detached u_hat, e_hat, r (N, d), lambda (N, 1) in u's compute dtype, and rows too small (N, 1).

    Computed in float64: r = normalize(u_hat + e_hat) is ill-conditioned for nearly
    opposite u and e (the sum cancels), and float32 would lose its direction.
    r = 0 where |u_hat + e_hat| < eps (exactly opposite: the Jacobian is then the
    reflection lambda (I - 2 u_hat u_hat^T)); norms are clamped at eps.
    """
    ct = torch.promote_types(u.dtype, torch.float32)
    with torch.no_grad():
        u64, e64 = u.detach().double(), e.detach().double()
        un = u64.norm(dim=-1, keepdim=True)
        en = e64.norm(dim=-1, keepdim=True)
        u_hat = u64 / un.clamp_min(eps)
        e_hat = e64 / en.clamp_min(eps)
        s = u_hat + e_hat
        sn = s.norm(dim=-1, keepdim=True)
        r = s * torch.where(sn < eps, 0.0, 1.0 / sn.clamp_min(eps))
        lam = en / un.clamp_min(eps)
        small = (un < eps) | (en < eps)
        return u_hat.to(ct), e_hat.to(ct), r.to(ct), lam.to(ct), small


def rotation_trick(u: Tensor, e: Tensor, eps: float = 1e-6) -> Tensor:
    """The literal formula: lambda (u - 2 (u.r) r + 2 (u.u_hat) e_hat), u_hat, e_hat, r, lambda detached.

    u, e: (N, d) -> (N, d) in float32 at least (float64 stays float64, half is promoted).
    Its value is e up to rounding; its Jacobian in u is lambda (I - 2 r r^T + 2 e_hat u_hat^T),
    lambda = |e| / |u|, r = normalize(u_hat + e_hat) (see `_rotation_geometry`).
    The reference for `quantize_estimate`, which computes the same gradient directly.
    """
    u_hat, e_hat, r, lam, _ = _rotation_geometry(u, e, eps)
    u = u.to(r.dtype)
    ur = (u * r).sum(-1, keepdim=True)
    uu = (u * u_hat).sum(-1, keepdim=True)
    return lam * (u - 2.0 * ur * r + 2.0 * uu * e_hat)


class _RotationTrick(torch.autograd.Function):
    """Forward: e. Backward: lambda (g - 2 r (r.g) + 2 u_hat (e_hat.g)) = (lambda R)^T g.

    The same value and gradient as `rotation_trick` (up to rounding), without building
    the forward product or autograd's graph of it: a third of the time on CPU.
    """

    @staticmethod
    def forward(ctx, u: Tensor, e: Tensor, eps: float) -> Tensor:  # type: ignore[override]
        u_hat, e_hat, r, lam, small = _rotation_geometry(u, e, eps)
        # Rows with |u| or |e| below eps: lambda = 1, r = u_hat = 0, i.e. the STE's gradient g.
        lam = torch.where(small, 1.0, lam)
        keep = (~small).to(r.dtype)
        ctx.save_for_backward(u_hat * keep, e_hat, r * keep, lam)
        ctx.in_dtype = u.dtype
        return e.detach().to(u.dtype).clone()

    @staticmethod
    def backward(ctx, g: Tensor) -> tuple[Tensor, None, None]:  # type: ignore[override]
        u_hat, e_hat, r, lam = ctx.saved_tensors
        g = g.to(r.dtype)
        gr = (g * r).sum(-1, keepdim=True)
        ge = (g * e_hat).sum(-1, keepdim=True)
        grad = lam * (g - 2.0 * gr * r + 2.0 * ge * u_hat)
        return grad.to(ctx.in_dtype), None, None


def quantize_estimate(u: Tensor, e: Tensor, estimator: str, eps: float = 1e-6) -> Tensor:
    """Forward value exactly e (bit for bit), gradient in u from the estimator. u, e: (N, d) -> (N, d).

    "ste": gradient passed unchanged (e + u - sg(u): the estimator u + sg(e - u), exact in value).
    "rotation": gradient lambda R^T g, R = I - 2 r r^T + 2 e_hat u_hat^T, as `rotation_trick`
    gives it; rows with |u| or |e| below eps fall back to the STE. Output in u's dtype.
    """
    e = e.detach()
    if estimator == "ste":
        return e.to(u.dtype) + (u - u.detach())
    if estimator != "rotation":
        raise ValueError(f"unknown estimator {estimator!r}")
    return _RotationTrick.apply(u, e, eps)


def estimates_by_stage(U: Tensor, E: Tensor, estimator: str, eps: float) -> tuple[tuple[Tensor, ...], Tensor]:
    """Each stage's estimate (value: its code e; gradient in its input u by the estimator), (N, d) each, and
    the commitment sum over stages of mean (u - e)^2, from inputs U and codes E (M', N, d), stage by stage."""
    pairs = list(zip(U.unbind(0), E.unbind(0), strict=True))
    commit = sum((u - e).pow(2).mean() for u, e in pairs)
    return tuple(quantize_estimate(u, e, estimator, eps) for u, e in pairs), commit


def estimates_batched(U: Tensor, E: Tensor, estimator: str, eps: float) -> tuple[tuple[Tensor, ...], Tensor]:
    """The same as `estimates_by_stage` in one call over all M' N rows (equal values; sums may round apart)."""
    q = quantize_estimate(U.flatten(0, 1), E.flatten(0, 1), estimator, eps).view_as(U).unbind(0)
    return q, (U - E).pow(2).mean((1, 2)).sum()


@dataclass
class RVQOutput:
    """What one quantizer forward gives. N: batch, M: stages, d: dim; depth: active stages M'."""

    yhat: Tensor  # (N, d) sum of the active stages' codes (value), gradient to y by the estimator
    indices: Tensor  # (N, M) int64, -1 for inactive stages
    codes: tuple[Tensor, ...]  # depth tensors (N, d): the chosen code of each active stage (detached)
    residual_norms: Tensor  # (M + 1,) mean |r^(m+1)| after m stages (index 0: |y|); NaN beyond depth
    perplexity: Tensor  # (M,) exp(entropy of the batch's code histogram); NaN for inactive stages
    usage: Tensor  # (M,) fraction of the K codes chosen at least once in the batch; NaN inactive
    revived: Tensor  # (M,) int64: dead codes re-initialised by this forward (training only)
    commit_loss: Tensor  # () beta / M' * sum over active stages of mean (r - sg(e))^2
    depth: int  # M'


class ResidualVQ(nn.Module):
    """y (N, d) -> RVQOutput; `lookup(indices, depth)` -> (N, d). See the module docstring.

    Buffers (the checkpoint keys under this module): embed (M, K, d) the codes,
    embed_sum (M, K, d) and cluster_size (M, K) the EMA state, initialised (M,) bool.
    `synchronized`: keep the codebooks identical across the ranks of a process group (see the module
    docstring); every rank must then run the same training forwards.
    """

    synchronized: bool = False

    def __init__(self, spec: RVQSpec) -> None:
        super().__init__()
        self.spec = spec
        M, K, d = spec.stages, spec.codes, spec.dim
        embed = torch.randn(M, K, d) / math.sqrt(d)
        self.register_buffer("embed", embed)
        self.register_buffer("embed_sum", embed.clone())
        self.register_buffer("cluster_size", torch.ones(M, K))
        self.register_buffer("initialised", torch.zeros(M, dtype=torch.bool))
        # Python-side "every stage initialised", so that training steps need no device sync for it.
        self._ready = False
        self.register_load_state_dict_post_hook(lambda module, _keys: setattr(module, "_ready", False))

    # ------------------------------------------------------------------ forward

    def sample_depth(self) -> int:
        """M' ~ U{1..M} (global torch RNG) with dropout in training, else M."""
        M = self.spec.stages
        if self.training and self.spec.dropout:
            depth = torch.randint(1, M + 1, ())
            if self.synchronized:
                depth = distributed.broadcast_(depth.to(self.embed.device))
            return int(depth.item())
        return M

    def forward(self, y: Tensor, depth: int | None = None) -> RVQOutput:
        """y: (N, d). depth: active stages (default: sampled by `sample_depth`)."""
        spec = self.spec
        M, K = spec.stages, spec.codes
        if y.ndim != 2 or y.shape[1] != spec.dim:
            raise ValueError(f"ResidualVQ expects (N, {spec.dim}), got {tuple(y.shape)}")
        depth = self.sample_depth() if depth is None else int(depth)
        if not 1 <= depth <= M:
            raise ValueError(f"depth must be in 1..{M}, got {depth}")
        N = y.shape[0]
        update = self.training
        sync = update and self.synchronized and distributed.is_initialized()
        residual = y
        inputs, chosen, codes = [], [], []  # per active stage: its input r^(m), indices, codes
        for m in range(depth):
            u = residual
            if update and not self._ready and not bool(self.initialised[m]):
                self._init_stage(m, u.detach())
            idx = self._nearest(u.detach(), self.embed[m])
            # A detached copy: no loss reaches the codebook, and in-place EMA updates cannot touch e.
            e = self.embed[m][idx].detach().to(u.dtype)
            residual = u - e
            inputs.append(u)
            chosen.append(idx)
            codes.append(e)
        if update and not self._ready:
            self._ready = bool(self.initialised.all())
        # The stages' estimators and commitment terms in one batch: the value of each stage's estimate is its
        # code, so the estimators only shape the gradient, which reaches y through each r^(m) alike.
        U, E = torch.stack(inputs), torch.stack(codes)  # (M', N, d); U carries y's gradient
        q, commit = self._estimates(U, E)
        yhat = q[0]
        for m in range(1, depth):
            yhat = yhat + q[m]  # stage by stage: the order (and rounding) of `lookup`
        # Statistics and EMA updates of all active stages at once: stage m's update touches codebook m
        # only, which no later stage reads, so deferring it past the loop changes nothing.
        with torch.no_grad():
            U, idx = U.detach(), torch.stack(chosen)  # (M', N, d), (M', N)
            flat = (idx + torch.arange(depth, device=idx.device).unsqueeze(-1) * K).flatten()  # (M' N,)
            ones = torch.ones_like(flat, dtype=torch.float32)
            counts = torch.zeros(depth * K, device=y.device).index_add_(0, flat, ones).view(depth, K)  # (M', K)
            # index_add_, not bincount: bincount syncs with the host on CUDA (it sizes its output)
            if sync:
                distributed.all_reduce_sum_(counts)
            revived = torch.zeros(M, dtype=torch.long, device=y.device)
            if update:
                revived[:depth] = self._ema_update(U, flat, counts, sync)
            n_total = counts[0].sum()  # samples behind the counts (all ranks')
            nan = float("nan")
            indices = torch.full((N, M), -1, dtype=torch.long, device=y.device)
            indices[:, :depth] = idx.t()
            norms = torch.full((M + 1,), nan, device=y.device)
            norms[:depth] = U.norm(dim=-1).mean(-1)
            norms[depth] = residual.detach().norm(dim=-1).mean()
            p = counts / n_total
            perplexity = torch.full((M,), nan, device=y.device)
            perplexity[:depth] = torch.exp(-(p * torch.log(p.clamp_min(1e-30))).sum(-1))
            usage = torch.full((M,), nan, device=y.device)
            usage[:depth] = (counts > 0).float().mean(-1)
        return RVQOutput(
            yhat=yhat,
            indices=indices,
            codes=tuple(codes),
            residual_norms=norms,
            perplexity=perplexity,
            usage=usage,
            revived=revived,
            commit_loss=spec.beta * commit / depth,
            depth=depth,
        )

    def _estimates(self, U: Tensor, E: Tensor) -> tuple[tuple[Tensor, ...], Tensor]:
        """`estimates_batched` on a GPU (fewer kernels), `estimates_by_stage` on the CPU (2x faster there)."""
        how = estimates_by_stage if U.device.type == "cpu" else estimates_batched
        return how(U, E, self.spec.estimator, self.spec.eps)

    def lookup(self, indices: Tensor, depth: int | None = None) -> Tensor:
        """Sum of the codes of the first `depth` stages (default M): (N, M) int -> (N, d).

        Indices of stages beyond depth are ignored (they may be -1); those of active
        stages must lie in 0..K-1. Summed stage by stage, in the order `forward` sums.
        """
        M, K = self.spec.stages, self.spec.codes
        depth = M if depth is None else int(depth)
        if indices.ndim != 2 or indices.shape[1] != M:
            raise ValueError(f"indices must be (N, {M}), got {tuple(indices.shape)}")
        if not 0 <= depth <= M:
            raise ValueError(f"depth must be in 0..{M}, got {depth}")
        active = indices[:, :depth]
        if active.numel() and bool(((active < 0) | (active >= K)).any()):
            raise ValueError(f"code indices of the {depth} active stages must lie in 0..{K - 1}")
        out = self.embed.new_zeros(indices.shape[0], self.spec.dim)
        for m in range(depth):
            out = out + self.embed[m][active[:, m]]
        return out

    # ------------------------------------------------------------------ codebook updates

    @staticmethod
    def _nearest(u: Tensor, codebook: Tensor, chunk: int = 1024) -> Tensor:
        """argmin_k |u - e_k|^2 = argmax_k (2 u.e_k - |e_k|^2). u: (N, d), codebook: (K, d) -> (N,).

        On the CPU rows go in chunks so that the (chunk, K) score matrix stays in cache (2x faster); on a GPU
        in one product (fewer kernels).
        """
        cb = codebook.to(u.dtype)
        neg_sq, cbt = -(cb * cb).sum(-1), cb.t()
        if u.shape[0] <= chunk or u.device.type != "cpu":
            return torch.addmm(neg_sq, u, cbt, alpha=2.0).max(dim=-1).indices
        return torch.cat([torch.addmm(neg_sq, x, cbt, alpha=2.0).max(dim=-1).indices for x in u.split(chunk)])

    @torch.no_grad()
    def _sample(self, u: Tensor, n: int) -> Tensor:
        """n rows of u (N, d) at random: without replacement when N >= n."""
        N = u.shape[0]
        pick = torch.randperm(N, device=u.device)[:n] if n <= N else torch.randint(0, N, (n,), device=u.device)
        return u[pick].to(self.embed.dtype)

    @torch.no_grad()
    def _init_stage(self, m: int, u: Tensor) -> None:
        self.embed[m] = self._sample(u, self.spec.codes)
        if self.synchronized:
            distributed.broadcast_(self.embed[m])
        self.embed_sum[m] = self.embed[m]
        self.cluster_size[m] = 1.0
        self.initialised[m] = True

    @torch.no_grad()
    def _ema_update(self, U: Tensor, flat: Tensor, counts: Tensor, sync: bool = False) -> Tensor:
        """One EMA step of the first M' stages; returns the dead codes revived per stage (M',).

        U: (M', N, d) each stage's input residuals; flat: (M' N,) their codes as m * K + k; counts: (M', K)
        assignments (already summed over the ranks when `sync`; the sums are summed here, and refills are
        rank 0's residuals).
        """
        spec = self.spec
        depth, N, d = U.shape
        K, decay, a = spec.codes, spec.decay, slice(0, depth)
        sums = torch.zeros(depth * K, d, dtype=self.embed_sum.dtype, device=U.device)
        sums = sums.index_add_(0, flat, U.flatten(0, 1).to(sums.dtype)).view(depth, K, d)
        if sync:
            distributed.all_reduce_sum_(sums)
        self.cluster_size[a].mul_(decay).add_(counts.to(self.cluster_size.dtype), alpha=1.0 - decay)
        self.embed_sum[a].mul_(decay).add_(sums, alpha=1.0 - decay)
        c = self.cluster_size[a]
        n = c.sum(-1, keepdim=True)
        smoothed = (c + spec.laplace_eps) / (n + K * spec.laplace_eps) * n
        self.embed[a] = self.embed_sum[a] / smoothed.unsqueeze(-1)
        if spec.dead_code_threshold <= 0.0:
            return torch.zeros(depth, dtype=torch.long, device=U.device)
        dead = (c < spec.dead_code_threshold).unsqueeze(-1)  # (M', K, 1); applied with where: no device sync
        pick = torch.randint(0, N, (depth, K), device=U.device)  # a random residual of the stage, per code
        fresh = U[torch.arange(depth, device=U.device).unsqueeze(-1), pick].to(self.embed.dtype)  # (M', K, d)
        if sync:
            distributed.broadcast_(fresh)
        self.embed[a] = torch.where(dead, fresh, self.embed[a])
        self.embed_sum[a] = torch.where(dead, fresh, self.embed_sum[a])
        self.cluster_size[a] = torch.where(dead.squeeze(-1), torch.ones_like(c), c)
        return dead.sum((1, 2))
