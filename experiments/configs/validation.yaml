# configs/default.yaml with the held-out maps moved to the validation seeds (200000+), for
# `hmars eval --config` when choosing a setting; the test maps (100000+) confirm it.
# Every field is documented in hmars_rl/envs/config.py and hmars_rl/experiment.py.
env:
  defuse:
    mask_idle: true
train:
  eval:
    heldout_seed: 200000
