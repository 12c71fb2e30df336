# Dynamic cloth manipulation considering material change (dpmpb.tasks.cloth): two arms swing a foam cloth.
# s = {z, f, l}, u = {theta_ref, k_ref}, as in the paper's Musashi-W experiment. Units: N m, rad, N m/rad; one
# step = 0.2 s. Conditions: soft-1, soft-2, hard-1, hard-3; unseen: hard-2.
# The image signal z validates once the image pipeline (branch `imaging`) is in; until then the env is tested
# directly (tests/tasks/test_cloth.py reads this file as plain YAML only).
signals:
  - {name: z, kind: image, size: [64, 64], latent: 16, camera: camera}   # the fixed camera's frame, its latent
  - {name: f, kind: state, dim: 4}          # joint torques (N m): shoulder, elbow of the left arm, then the right
  - {name: l, kind: state, dim: 4}          # joint angles (rad), same order
  - name: theta_ref                         # shoulder and elbow pitch targets (rad), the same for both arms
    kind: control
    dim: 2
    min: [-1.0, 0.0]
    max: [1.0, 1.2]
  - {name: k_ref, kind: control, dim: 1, min: 15.0, max: 150.0}   # arm stiffness (N m/rad)

model:
  pb_dim: 2                                 # the paper's
  units: [32, 24, 16, 16, 16, 16, 24, 32]   # small, for CPU training (tentative)
  mean_variance: false

train:                                      # tentative: the experiment tunes these
  n_step: 10
  n_burn: 5
  batch: 64
  epochs: 200
  lr: 0.001
  pb_lr: 0.01
  l_thre: 0.2                               # the paper's: u leaves the output, giving an STM
  keep: [z, f]                              # the controller's target and penalty, so always outputs (their L_n is
                                            # still reported; z's was 0.208 at tuning seed 100, at l_thre 0.2)
  seed: 0

online:
  n_thre: 30
  n_max: 200                                # the paper adapted on about 120 steps

# The paper's eq. (loss-detailed): ||m_t (x) (z_ref - z)||_2 + w1 ||f||_2, with m_t 1 every N_periodic steps
# (shifted each step). N_periodic = 6: the period of cloth.TARGET_SWING, whose spread-out frame is the target
# (cloth.target). Tentative weights and horizon (two periods); z_ref comes from the caller.
control:
  horizon: 12
  n_batch: 8
  n_epoch: 10
  gamma_max: 1.0
  normalize_grad: true
  objective:
    - {term: target, signal: z, weight: 1.0, period: 6}
    - {term: minimize, signal: f, weight: 0.01, normalized: false}

# observation indexes the env's "state" vector (the frame comes under the image signal's camera key).
env:
  observation: {f: [0, 1, 2, 3], l: [4, 5, 6, 7]}
  action: {theta_ref: [0, 1], k_ref: [2]}
  entry: "dpmpb.tasks.cloth:make"
  period: 0.2
