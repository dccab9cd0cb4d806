# A training run of seconds that passes through every phase (teacher data, cloning, a DAgger
# round, the critic warm-up, MAPPO with the KL to the clone and after its decay): train it with
# the code before and after a change meant to keep the numbers, and compare with
# experiments/same_weights.py.
env:
  defuse:
    mask_idle: true
train:
  name: bitcheck
  train_maps: 3
  threads: 1
  teacher:
    envs: 6
    steps: 40
    bc_epochs: 2
    dagger_rounds: 1
    dagger_epochs: 1
    workers: 1
  ppo:
    iterations: 4
    envs: 8
    rollout_steps: 32
    minibatch_size: 128
    critic_warmup_iterations: 1
    region_samples: 64
    kl_decay_iterations: 2     # iterations 2 and 3 run with the KL's weight at 0 (the teacher only logged)
  eval:
    maps: 0
