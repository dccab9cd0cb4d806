# experiments/configs/validation.yaml without env.defuse.mask_idle: the 2026-12-17 ablation
# (docs/BENCHMARKS.md, "The split-defusal deadlock"), validation maps 200000+.
# Every field is documented in hmars_rl/envs/config.py and hmars_rl/experiment.py.
train:
  eval:
    heldout_seed: 200000
