# The STE ablation of hmp_rt.yaml (paper Sec. V-D): the same run with the straight-through
# estimator instead of the rotation trick. Only the name and hmp.rvq.estimator differ.
extends: hmp_rt.yaml
name: hmp_ste
hmp:
  rvq:
    estimator: ste
