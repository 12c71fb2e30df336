# Imitation learning considering motion style (the paper's MusashiLarm experiment, simulated by
# dpmpb.tasks.musclearm). s = {z, f}, u = l_ref; 5 Hz. Conditions: the demonstrator's style, <speed>_<elbow>:
# slow_low, slow_high, fast_low, fast_high; unseen: mid_mid. Demonstrations: dpmpb collect --env musclearm
# --condition fast_high --teach dpmpb.tasks.musclearm:teacher --episodes 8 --steps 100 -o data/
signals:
  - {name: z, kind: image, size: [64, 64], latent: 8, camera: camera}   # the fixed camera's frame, encoded
  - {name: f, kind: state, dim: 10}        # muscle tensions, N (MUSCLES order)
  - name: l_ref                            # muscle target lengths, m (absolute; L_MIN, L_MAX)
    kind: control
    dim: 10
    min: [0.160, 0.193, 0.195, 0.201, 0.209, 0.215, 0.143, 0.235, 0.217, 0.231]
    max: [0.340, 0.367, 0.310, 0.367, 0.342, 0.338, 0.320, 0.391, 0.316, 0.316]

model:
  pb_dim: 3                                  # the paper's
  units: [32, 24, 16, 16, 16, 16, 24, 32]    # small, for CPU training (tentative)
  mean_variance: false

train:                                       # tentative: the experiment tunes these
  n_step: 10
  n_burn: 5
  batch: 64
  epochs: 200
  lr: 0.001
  pb_lr: 0.01
  l_thre: 0.3                                # the paper's losses were all low (0.013-0.067): a CTM
  structure: auto
  seed: 0

online:
  n_thre: 20
  n_max: 100                                 # the paper updated on about 100 steps
  # The paper's eq. (style-loss): |s_data - s_pred| + w1 |u_pred[3:T] - u_pred[2:T-1]|, w1 < 0 to speed the
  # motion up, over the model's own rollout from the first observed row (tentative weight).
  objective:
    - {term: smooth, signal: l_ref, weight: -0.1, start: 1}

env:
  observation: {f: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]}     # indices into observation["state"]
  action: {l_ref: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]}
  entry: "dpmpb.tasks.musclearm:make"
  period: 0.2
