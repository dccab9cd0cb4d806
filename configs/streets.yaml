# The street-map team (issue 28): the graph region policy, trained on the four training street
# maps and on procedural 256 x 256 maps, in the study's 450-step window. Sized for about 45 min
# on this 2-core machine; `hmars eval` on Boston_0_256 and the unseen NewYork_0_256 reads it
# (docs/BENCHMARKS.md, "The street-map team"). Fields not named keep the dataclass defaults.
env:
  map: {height: 256, width: 256}
  max_steps: 450
  defuse: {mask_idle: true}
train:
  name: streets
  train_maps: 2
  street_maps: [Berlin_0_256, Berlin_1_256, Boston_0_256, Paris_1_256]
  policy:
    region_arch: graph
    region_patch: 4     # a 4 x 4 patch and 32-wide tokens: a 218-region map costs 4x less per token than 8 x 8 and 64
    graph_hidden: 32
  teacher:
    envs: 16
    steps: 450
    region_every: 6
    bc_epochs: 6
    dagger_rounds: 1
    dagger_epochs: 3
    workers: 2
  ppo:
    iterations: 20
    envs: 8
    rollout_steps: 32
    minibatch_size: 512
    critic_warmup_iterations: 3
    region_samples: 256
    kl_decay_iterations: 20
  eval:
    maps: 0
