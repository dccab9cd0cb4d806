# Is the street-map clone short of capacity? streets_dagger3.yaml's budget with one DAgger round and
# the graph policy's default patch (8) and token width (64) instead of 4 and 32.
env:
  map: {height: 256, width: 256}
  max_steps: 450
  defuse: {mask_idle: true}
train:
  name: streets_wide
  train_maps: 2
  street_maps: [Berlin_0_256, Berlin_1_256, Boston_0_256, Paris_1_256]
  policy: {region_arch: graph, region_patch: 8, graph_hidden: 64}
  teacher: {envs: 12, steps: 450, region_every: 6, bc_epochs: 4, dagger_rounds: 1,
    dagger_epochs: 2, workers: 2}
  ppo: {iterations: 0}
  eval: {maps: 0}
