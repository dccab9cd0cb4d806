# The embedded default: what `make train` and `make demo` run with no arguments, sized for a
# 2-core CPU. The defaults live in one place, the config dataclasses, where every field is
# documented (`hmars_rl/envs/config.py`, `hmars_rl/trainers/config.py`, `hmars_rl/experiment.py`;
# `hmars train` writes the whole config to `runs/<name>/config.yaml`). This file names only
# what the embedded default sets otherwise; tests/test_config_cli.py names the same fields.
env:
  defuse:
    mask_idle: true   # the action mask allows defusing only where it advances a mine
