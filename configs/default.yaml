# The embedded default: what `make demo` (and later `make train`) run with no arguments.
# Sized for a 2-core CPU. Every field is documented in hmars_rl/envs/config.py and
# hmars_rl/experiment.py; unknown keys and wrong types are refused with the field's name.
# The dataclasses hold the defaults: this file restates them, and differs only where it says so
# (tests/test_config_cli.py fails on any other difference).
env:
  map:
    source: procedural      # seeded city blocks; the street maps are for evaluation
    generator: city
    height: 64
    width: 64
    seed: 0
    cell_size_m: 3.0        # the paper's study map: 3 m cells
    connectivity: 4
  hierarchy:
    levels: 2               # regions -> cells; round(sqrt(N)) regions
    seed: 0
    cache: true
  targets:
    n_targets: 8
    prior: hotspot
    n_hotspots: 3
    hotspot_sigma: 6.0
    hotspot_floor: 0.2
  drones:                   # faster, wide sensor, MARS's pd/pfa, fly over buildings
    count: 2
    speed: 2
    sensor_radius: 3.0
    line_of_sight: false
    pd: 0.99
    pfa: 0.10
    confirm_radius: 0.0
    can_defuse: false
    fly_over_obstacles: true
  humans:                   # walking speed, narrow sensor, confirm radius, the only defusers
    count: 2
    speed: 1
    sensor_radius: 2.0
    line_of_sight: true
    pd: 0.9
    pfa: 0.05
    confirm_radius: 1.0
    can_defuse: true
    fly_over_obstacles: false
  start: together
  defuse:
    mode: dyadic            # paper 4.3: both humans within the radius, both defusing
    radius: 1.5
    steps: 3
    mask_idle: true         # differs from the dataclass default on purpose: defuse only where it advances a mine
  reward:
    confirm: 1.0
    defuse: 5.0
    entropy: 0.05
    time_penalty: 0.01
  observation:
    global_size: 32
    window_radius: 5
  max_steps: 300
  seed: 0
demo:
  batch_size: 16
  steps: 100
  policy: random
  out: out/demo
train:                      # `make train`: imitation of tabular H-MARS, then MAPPO (hmars_rl/trainers/config.py)
  name: default
  runs_dir: runs
  train_maps: 32            # procedural maps with seeds env.map.seed .. +31
  seed: 0
  threads: 2
  checkpoint_every: 5
  keep_checkpoints: 3
  policy:
    region_hidden: 16
    cell_hidden: 128
    cell_channels: 16
    critic_hidden: 128
    option_timeout: 4       # a region option ends on arrival or after 4 steps
    region_draws: shared_by_humans   # the humans draw their region choices from one number per step
  teacher:
    envs: 64
    steps: 300
    region_every: 4          # region images dominate cloning time; the cells need the data more
    bc_epochs: 8
    dagger_rounds: 4         # the learner's whole team drives, the teacher labels what it visits
    dagger_beta: 0.5
    dagger_epochs: 4
    dagger_epoch_size: aggregate   # each DAgger epoch passes over all the data so far ("round": one round's worth, 0.77 vs 0.83)
    batch_size: 256
    lr: 0.001
    workers: 2
  ppo:
    iterations: 80          # 20 gave no measurable gain over imitation, 80 with the KL over 60 did (docs/BENCHMARKS.md)
    envs: 32
    rollout_steps: 64
    epochs: 1               # one pass per rollout learned as much as three, at 1.55x the throughput (docs/BENCHMARKS.md)
    minibatch_size: 1024
    lr: 0.0003
    lr_schedule: constant   # or linear: CleanRL's annealing to 0 over the iterations
    gamma: 0.99
    lmbda: 0.95
    clip_epsilon: 0.2
    entropy_coef: 0.005
    critic_coef: 0.5
    max_grad_norm: 1.0
    kl_coef: 0.5
    kl_decay_iterations: 60
    critic_warmup_iterations: 3
    train_levels: both
    region_samples: 512
  collector:                # where rollouts are collected (docs/SCALING.md); direct is the fastest sync layout on 2 cores
    backend: direct         # direct | process | ray
    num_collectors: 1
    sync: true
    ray_address: ""         # "" starts a local Ray instance; "auto" joins a running cluster
    ray_cpus_per_collector: 1.0
  eval:
    maps: 50                # held-out maps, seeds 100000.. (never trained on)
    steps: 300
    heldout_seed: 100000
