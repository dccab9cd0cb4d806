env:
  map:
    source: procedural
    name: null
    generator: city
    height: 64
    width: 64
    seed: 0
    params: {}
    cell_size_m: 3.0
    connectivity: 4
    maps_dir: null
  hierarchy:
    levels: 2
    n_regions: null
    seed: 0
    cache: true
    cache_dir: null
  targets:
    n_targets: 8
    prior: hotspot
    n_hotspots: 3
    hotspot_sigma: 6.0
    hotspot_floor: 0.2
    prior_image: null
  drones:
    count: 2
    speed: 2
    sensor_radius: 3.0
    line_of_sight: false
    pd: 0.99
    pfa: 0.1
    confirm_radius: 0.0
    can_defuse: false
    fly_over_obstacles: true
  humans:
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
  start_cells: null
  defuse:
    mode: dyadic
    radius: 1.5
    steps: 3
    mask_idle: true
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
train:
  name: default
  runs_dir: runs
  train_maps: 32
  seed: 0
  threads: 2
  checkpoint_every: 5
  keep_checkpoints: 3
  policy:
    region_hidden: 16
    cell_hidden: 128
    cell_channels: 16
    critic_hidden: 128
    option_timeout: 4
    region_draws: shared_by_humans
  teacher:
    envs: 64
    steps: 300
    region_every: 4
    bc_epochs: 8
    dagger_rounds: 4
    dagger_beta: 0.5
    dagger_epochs: 4
    dagger_epoch_size: aggregate
    augment_cells: false
    augment_regions: false
    batch_size: 256
    lr: 0.001
    workers: 2
  ppo:
    iterations: 80
    envs: 32
    rollout_steps: 64
    epochs: 1
    minibatch_size: 1024
    lr: 0.0003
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
  collector:
    backend: direct
    num_collectors: 1
    sync: true
    ray_address: ''
    ray_cpus_per_collector: 1.0
  eval:
    maps: 50
    steps: 300
    heldout_seed: 100000
guidance:
  modality: both
  heatmap: 4
  streams: []
  changes: []
  horizon_cells: 10.0
  level: -1
  hysteresis: true
  switch_margin: 0.1
  switch_margin_abs: 0.02
  match_radius_cells: 1.5
  step_seconds: 2.0
  steer: true
  dynamic_contest: 0.1
  dynamic_hold_steps: 5
  justification: auto
  n_alternatives: 3
  arrow_cells: 4
  max_heatmap_items: 4096
  value_digits: 4
study:
  dyads: 30
  conditions:
  - 1
  - 2
  - 3
  map: Boston_0_256
  steps: 450
  planner: hmars
  seed: 0
  workers: 2
  participant:
    compliance:
    - 0.6
    - 0.9
    rationality:
    - 4.0
    - 12.0
    distance_scale_cells: 40.0
    arrow_trust: 0.2
    hold_steps: 15
    near_cells: 2.0
  confederate:
    compliance: 1.0
    sight_cells: 5.0
  switching:
    min_dwell_s: 60.0
    max_dwell_s: null
    after_defuse_s: 10.0
    transit: both
    balance: time
    margin_s: 0.0
    margin_windows: 0
    first: alternate
  granger:
    window_s: 60.0
    step_s: 20.0
    max_lag: 3
    ic: bic
    alpha: 0.05
    velocity: axis0
  axes: true
  heatmap_window_share: 0.5
  test: wilcoxon
