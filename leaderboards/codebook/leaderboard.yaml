name: codebook
title: Codebook (latent statistics)
description: >
  The HMP's residual quantizer on expert rollouts (policy = the expert, HMP = the prior under test);
  ranked on the quantization error ‖y − ŷ‖. Paper: 0.14 (rotation trick) vs 0.34 (STE), perplexity 728 vs 684.
task: codebook
protocol: specs/protocols/codebook.yaml
primary: quant_error
columns: [perplexity, coarse_residual, action_mse]
tolerance: {rel: 0.05, abs: 0.0, ci_overlap: true}
