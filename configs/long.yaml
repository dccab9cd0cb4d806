# The long run (docs/BENCHMARKS.md): the default task and team, more teacher data, six DAgger
# rounds, and 200 MAPPO iterations with the KL to the clone decaying over 100 and the learning
# rate annealed to 0. Fields not named here keep the dataclass defaults (configs/default.yaml is
# not read), so env.defuse.mask_idle is named as configs/default.yaml names it.
env:
  defuse:
    mask_idle: true
train:
  name: long
  train_maps: 64
  checkpoint_every: 10
  teacher:
    envs: 96
    dagger_rounds: 6
  ppo:
    iterations: 200
    kl_decay_iterations: 100
    lr_schedule: linear   # annealed to 0: a constant rate destabilised the last iterations (CHANGELOG.md)
