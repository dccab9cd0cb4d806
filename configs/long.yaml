# The long run of the benchmarks (docs/BENCHMARKS.md): the default task and team, more teacher
# data, six DAgger rounds and ten times the MAPPO iterations (one epoch per update, the default). Fields not named here keep the
# embedded default (configs/default.yaml is not read; the dataclass defaults are the same).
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
