# Does more DAgger lift the street-map clone? configs/streets.yaml with three DAgger rounds (each
# epoch over one round's worth of the aggregate, so every round costs the same) and no MAPPO
# (its 20 iterations changed nothing measurable: results/eval_streets_boston_vs_clone.json).
env:
  map: {height: 256, width: 256}
  max_steps: 450
  defuse: {mask_idle: true}
train:
  name: streets_dagger3
  train_maps: 2
  street_maps: [Berlin_0_256, Berlin_1_256, Boston_0_256, Paris_1_256]
  policy:
    region_arch: graph
    region_patch: 4
    graph_hidden: 32
  teacher:
    envs: 12
    steps: 450
    region_every: 6
    bc_epochs: 4
    dagger_rounds: 3
    dagger_epochs: 2
    dagger_epoch_size: round
    workers: 2
  ppo:
    iterations: 0
  eval:
    maps: 0
