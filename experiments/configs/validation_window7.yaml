# experiments/configs/validation.yaml with observation.window_radius 7 (15 x 15 windows; the teacher's
# phase-1 window follows it): the wider-window probe of 2026-12-17 (docs/BENCHMARKS.md).
# Every field is documented in hmars_rl/envs/config.py and hmars_rl/experiment.py.
env:
  defuse:
    mask_idle: true
  observation:
    window_radius: 7
train:
  eval:
    heldout_seed: 200000
