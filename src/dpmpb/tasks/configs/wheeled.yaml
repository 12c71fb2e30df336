# Wheeled base with swivel casters (dpmpb.tasks.wheeled): floor recognition and variance-aware backing.
# s = w, u = w_ref, as in the paper's Fetch experiment. Units: m/s, rad/s; one step = 0.2 s.
signals:
  - {name: w, kind: state, dim: 2}        # measured body velocity: translation (m/s), rotation (rad/s)
  - name: w_ref                           # commanded body velocity: translation (m/s), rotation (rad/s)
    kind: control
    dim: 2
    min: [-0.3, -1.0]
    max: [0.3, 1.0]

# The paper's Fetch network: 2-dimensional PB, units [50, 20, 10, 10, 10, 10, 20, 50], mean and variance output
# (backing after a rotation gets stuck in about half of the trials: a stochastic transition).
model:
  pb_dim: 2
  units: [50, 20, 10, 10, 10, 10, 20, 50]
  mean_variance: true

# The paper: 9 episodes of about 600 steps of random commands, floors alternated. The experiment records 12
# episodes of 500 steps per floor (experiments/wheeled.py FULL; its `random_moves`) and sets the epochs itself.
train:
  n_step: 10
  n_burn: 5
  batch: 64
  epochs: 100
  lr: 0.001
  pb_lr: 0.01
  pb_l2: 0.0001
  l_thre: 0.3             # the paper's threshold; its selection removed u from the output (STM)
  structure: auto
  keep: [w]               # the controller's target (and the only state): always an output, whatever its L_n
  seed: 0

# The paper adapts p from about 150 steps (30 s) of data.
online:
  n_thre: 20
  n_max: 150
  batch: 16
  epochs: 3
  lr: 0.01
  momentum: 0.9

# Stable backing (paper eq. fetch-control-loss): h = ||w_ref_orig - w_pred||_2 + w1 ||v_pred||_2, w1 = 0.3.
# No ref: the caller sets w_ref_orig (e.g. straight back, (-0.2, 0)) at every step. Set the variance weight to 0
# for the paper's w1 = 0 baseline. horizon, gamma_max and n_epoch: the best of a grid (horizon 8 or 16, gamma_max
# 1 or 2, 3 or 10 epochs) on 72 tuning trials at experiment seeds 100-102 (`python -m
# dpmpb.experiments.tune_wheeled`): 49/72 here, 45 to 49 over the grid, the plain command 42/72.
control:
  horizon: 8
  n_batch: 4
  n_epoch: 3
  gamma_max: 2.0
  normalize_grad: true
  objective:
    - {term: target, signal: w, weight: 1.0}
    - {term: variance, signal: w, weight: 0.3}

anomaly:
  per_signal: true
  sigma: 3.0

env:
  entry: "dpmpb.tasks.wheeled:make"
  period: 0.2
  observation:
    w: [0, 1]
  action:
    w_ref: [0, 1]
