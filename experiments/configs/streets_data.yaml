# Is the street-map clone short of data? streets_dagger3.yaml's policy with one DAgger round and
# three times the teacher's environments (36 x 450 steps a round).
env:
  map: {height: 256, width: 256}
  max_steps: 450
  defuse: {mask_idle: true}
train:
  name: streets_data
  train_maps: 2
  street_maps: [Berlin_0_256, Berlin_1_256, Boston_0_256, Paris_1_256]
  policy: {region_arch: graph, region_patch: 4, graph_hidden: 32}
  teacher: {envs: 36, steps: 450, region_every: 6, bc_epochs: 4, dagger_rounds: 1,
    dagger_epochs: 2, workers: 2}
  ppo: {iterations: 0}
  eval: {maps: 0}
