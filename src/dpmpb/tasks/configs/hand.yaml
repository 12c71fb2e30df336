# Flexible musculoskeletal hand (dpmpb.tasks.hand): grasped-object recognition and grasp keeping.
# s = {l, f, theta, F}, u = dl_ref, as in the paper's first experiment. Units: m, N, rad; one step = 0.2 s.
signals:
  - {name: l, kind: state, dim: 8}        # muscle lengths relative to the straight posture (m)
  - {name: f, kind: state, dim: 8}        # muscle tensions (N, positive = pulling)
  - {name: theta, kind: state, dim: 2}    # wrist pitch, yaw (rad)
  - {name: F, kind: state, dim: 9}        # touch sensors, palm x3, index x2, ring x2, thumb x2 (N)
  - name: dl_ref                          # change of the muscle target lengths per step (m)
    kind: control
    dim: 8
    min: [-0.002, -0.002, -0.002, -0.002, -0.003, -0.003, -0.003, -0.003]
    max: [0.002, 0.002, 0.002, 0.002, 0.003, 0.003, 0.003, 0.003]

# Tentative: small enough to train on 2 CPU cores in minutes (the paper used an 8-dimensional PB).
model:
  pb_dim: 3
  units: [64, 64, 32, 32, 32, 32, 64, 64]
  mean_variance: false

train:
  n_step: 10
  n_burn: 5
  batch: 64
  epochs: 60
  lr: 0.001
  pb_lr: 0.05             # large: the p_k must separate before W learns to read the object off the inputs
  pb_l2: 0.0001
  l_thre: 0.3             # the paper's threshold; its selection removed u from the output (STM)
  structure: auto
  select_epochs: 20
  keep: [F, theta, l]     # the grasp-keeping objective's targets, so always outputs (their L_n is still reported):
                          # at experiment seed 1 (quick) selection dropped F (L_n 1.08) and the control step stopped
  seed: 0

online:
  n_thre: 20
  n_max: 200
  batch: 16
  epochs: 3
  lr: 0.01
  momentum: 0.9

# Grasp keeping (paper eq. hand-control-loss):
#   h = ||w1 (x) (F_pred - F_init)||_2 + w2 ||theta_pred - theta_init||_2 + w3 ||l_pred - l_init||_2,
#   w1[i] = 1 where F_pred >= F_init, w4 = 3 below (a contact sensor can only drop to 0 but rises to its rating).
# No ref: the caller sets the references to the state just before the push (the settled grasp).
# Horizon, learning rates and epochs are the paper's light preset. The paper gives no weights; F's is low because
# a downward push mostly lifts the object off the palm sensors, which no muscle command restores (measured: closing
# or opening the fingers raises F's part of the loss), so at weight 1 that part swamps the wrist's, which the
# muscles can hold. gamma_max: with normalised gradients, steps of 0.3 (normalised units) over the horizon.
control:
  horizon: 8
  n_batch: 4
  n_epoch: 3
  gamma_max: 0.3
  normalize_grad: true
  objective:
    - {term: target, signal: F, weight: 0.3, above: 1.0, below: 3.0}
    - {term: target, signal: theta, weight: 1.0}
    - {term: target, signal: l, weight: 0.5}

anomaly:
  per_signal: true
  sigma: 3.0

env:
  entry: "dpmpb.tasks.hand:make"
  period: 0.2
  observation:
    l: [0, 1, 2, 3, 4, 5, 6, 7]
    f: [8, 9, 10, 11, 12, 13, 14, 15]
    theta: [16, 17]
    F: [18, 19, 20, 21, 22, 23, 24, 25, 26]
  action:
    dl_ref: [0, 1, 2, 3, 4, 5, 6, 7]
