# Low-rigidity arm grasping by visual feedback whatever its joint offsets and camera position (the paper's MyCobot
# experiment, simulated by dpmpb.tasks.arm). s = z (the camera's image latent), u = theta_ref (6 joint targets in
# rad, then the gripper: 0 open, 1 closed); 1 Hz, a reach-grasp-return trial is 17 steps. Conditions: cameras c1,
# c2, c3 (25 mm apart) x joint offsets j0, j1 (3 deg); unseen: c2-j0.5, c4-j0.
signals:
  - {name: z, kind: image, size: [64, 64], latent: 16, camera: camera}   # the fixed camera's frame (obs "camera")
  - name: theta_ref
    kind: control
    dim: 7
    min: [-1.0, -0.6, 0.3, 0.0, -0.5, -1.2, 0.0]
    max: [1.0, 1.4, 2.5, 2.2, 0.5, 1.2, 1.0]

model:
  pb_dim: 2                                  # the paper's
  units: [64, 48, 32, 32, 32, 32, 48, 64]    # small, for CPU training (tentative)
  mean_variance: false

train:                                       # tentative: the experiment tunes these
  n_step: 10                                 # a window of 3 + 10 steps fits a 17-step trial
  n_burn: 3
  batch: 32
  epochs: 300
  lr: 0.001
  pb_lr: 0.01
  l_thre: 0.3                                # the paper found L1 = 0.088, L2 = 0.022: u inferred, a CTM
  structure: auto
  seed: 0

online:
  n_thre: 10
  n_max: 34                                  # two trials; the paper adapted within about 17 steps
  batch: 8
  epochs: 3
  lr: 0.01
  momentum: 0.9

anomaly:
  per_signal: true
  sigma: 3.0

env:
  entry: "dpmpb.tasks.arm:make"
  period: 1.0
  observation: {}                            # no numeric state; z's frames come from the observation's "camera"
  action:
    theta_ref: [0, 1, 2, 3, 4, 5, 6]
