# Codebook analysis of the paper (RT vs STE): latent norms, per-stage perplexity, residual after the
# coarse stages, converged losses, and the two ablations' fall rates. Each HMP folder carries the
# expert it was distilled from (runs/hmp_*/expert beside runs/hmp_*/hmp).
kind: eval
name: codebook_rt_vs_ste
sim: {backend: warp, device: cuda}
protocols: [codebook]
policies: [runs/hmp_rt/hmp, runs/hmp_ste/hmp]
out_dir: out
