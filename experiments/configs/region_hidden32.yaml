# A benchmark variant of configs/default.yaml (docs/BENCHMARKS.md, "A wider region policy"): the
# region policy with 32 channels instead of 16, and no evaluation at the end (validation maps do it).
# Every field is documented in hmars_rl/envs/config.py and hmars_rl/experiment.py.
env:
  defuse:
    mask_idle: true
train:
  name: region_hidden32
  policy:
    region_hidden: 32
  eval:
    maps: 0
