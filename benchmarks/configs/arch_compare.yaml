# The same-budget comparison of the region policies (issue 28): imitation then a few MAPPO
# iterations on procedural 64 x 64 maps, sized for minutes on a busy 2-core machine.
# `python benchmarks/compare_region_arch.py` trains it once per policy.region_arch.
env:
  defuse:
    mask_idle: true
train:
  name: arch_compare
  runs_dir: runs
  train_maps: 8
  threads: 1
  checkpoint_every: 100
  teacher:
    envs: 12
    steps: 120
    bc_epochs: 6
    dagger_rounds: 1
    dagger_epochs: 3
    workers: 2
  ppo:
    iterations: 6
    envs: 12
    rollout_steps: 48
    minibatch_size: 512
    critic_warmup_iterations: 2
    region_samples: 256
    kl_decay_iterations: 6
  eval:
    maps: 0
