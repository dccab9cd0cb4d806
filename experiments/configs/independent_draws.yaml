# experiments/configs/validation.yaml without env.defuse.mask_idle and with independent region
# draws: the 2026-12-17 ablation (docs/BENCHMARKS.md, "The split-defusal deadlock").
# Every field is documented in hmars_rl/envs/config.py and hmars_rl/experiment.py.
train:
  policy:
    region_draws: independent
  eval:
    heldout_seed: 200000
