# Balance control of a musculoskeletal humanoid considering changes in its body state (the paper's Musashi
# experiment, simulated by dpmpb.tasks.balance). s = {z, f, l}, u = l_ref; 5 Hz. Conditions: spine pitch x ankle
# offset (9, hard soles); unseen: sp+2.5_ao0, sp0_ao0_soft.
signals:
  - {name: z, kind: state, dim: 2}          # ZMP (x forward, y left), m, relative to the midpoint between the feet
  - {name: f, kind: state, dim: 8}          # ankle muscle tensions, N
  - {name: l, kind: state, dim: 8}          # ankle muscle lengths, m
  - {name: l_ref, kind: control, dim: 8, min: 0.2895, max: 0.2925}   # target lengths, m (L_STAND +- 1.5 mm)

model:
  pb_dim: 2                                  # the paper's
  units: [32, 24, 16, 16, 16, 16, 24, 32]    # small, for CPU training (tentative)
  mean_variance: false

train:                                       # tentative: the runner tunes these
  n_step: 10
  n_burn: 5
  batch: 64
  epochs: 300
  lr: 0.001
  pb_lr: 0.01
  l_thre: 0.2                                # the paper's: l_ref leaves the output, giving an STM
  seed: 0

online:
  n_thre: 30
  n_max: 300                                 # the paper adapted on about 280 steps

control:
  # Tuned on the push-recovery trials (full run's model, class-centroid and online p, TUNE seeds 0-4, pushes forward
  # and backward; confirmed on the EVAL seeds). E_z forward, online p (the paper's protocol), 4 postures, eval seeds,
  # full runs of experiment seeds 0 and 1: 0.086 and 0.090 against 0.238 without control and 0.178 with the paper's
  # PD gains, level with a tuned PD (0.086 over kp, kd >= 0) and above one tuned over both signs (0.075). Retried
  # on the model trained on held random draws (horizon 10-15, smoothness 0.1-1, ||u|| 0-0.3, 8 or 16 candidates,
  # 15 or 30 epochs, the first predicted ZMP in the target or not, squared norm; sp0_ao0 and sp-5_ao+5, centroid
  # p): 0.084-0.089 on the tune seeds against 0.086 for this setting. What bounds it is the model: trained on random
  # motion without external forces, it mispredicts the free sway just after a push (right after it, it predicts the
  # ZMP back near its reference while it stays 30 mm forward), so the first predicted ZMP, the one most wrong, is
  # left out of the target term (start: 1). Random pushes in the training data made it worse (0.106, 0.111).
  # 1-5 ms per step.
  horizon: 10                                # 2 s: two sway periods (about 1.0 s)
  n_batch: 8
  n_epoch: 15
  gamma_max: 2.0
  normalize_grad: true
  # The paper's eq. (balance-loss): ||z - z_ref|| + w1 ||f[3:T] - f[2:T-1]|| + w2 ||l[3:T] - l[2:T-1]|| + w3 ||u||.
  objective:
    - {term: target, signal: z, weight: 1.0, start: 1}   # z_ref from the caller: the standing ZMP (info["z_stand"])
    - {term: smooth, signal: f, weight: 0.3, start: 1}   # from the 2nd predicted step, as f[3:T] - f[2:T-1]
    - {term: smooth, signal: l, weight: 0.3, start: 1}
    - {term: target, signal: l_ref, weight: 0.02, ref: 0.291}   # ||u||: deviation from the standing targets

env:
  observation: {z: [0, 1], f: [2, 3, 4, 5, 6, 7, 8, 9], l: [10, 11, 12, 13, 14, 15, 16, 17]}
  action: {l_ref: [0, 1, 2, 3, 4, 5, 6, 7]}
  entry: "dpmpb.tasks.balance:make"
  period: 0.2
