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
  keep: [z, f, l]                            # the ZMP is the controller's target, f and l its smoothness terms,
                                             # so always outputs (their L_n is still reported): at one seed z's L_n
                                             # was 0.270 > l_thre, and selection dropped the target it needs
  seed: 0

online:
  n_thre: 30
  n_max: 300                                 # the paper adapted on about 280 steps

control:
  # Defaults for `dpmpb control` with this config. The experiment (dpmpb.experiments.balance) does not use these
  # two: it chooses gamma_max and the smoothness weight at run time on tuning pushes that its evaluation never sees
  # (CONTROL_GRID, experiments/tune_balance.py), and reports the choice. 1-5 ms per step.
  horizon: 10                                # 2 s: two sway periods (about 1.0 s)
  n_batch: 8
  n_epoch: 15
  gamma_max: 8.0
  normalize_grad: true
  # The paper's eq. (balance-loss): ||z - z_ref|| + w1 ||f[3:T] - f[2:T-1]|| + w2 ||l[3:T] - l[2:T-1]|| + w3 ||u||.
  objective:
    - {term: target, signal: z, weight: 1.0, start: 1}   # z_ref from the caller: the standing ZMP (info["z_stand"])
    - {term: smooth, signal: f, weight: 0.3, start: 1}   # from the 2nd predicted step, as f[3:T] - f[2:T-1]
    - {term: smooth, signal: l, weight: 0.3, start: 1}
    - {term: target, signal: l_ref, weight: 0.1, ref: 0.291}   # ||u||: deviation from the standing targets

env:
  observation: {z: [0, 1], f: [2, 3, 4, 5, 6, 7, 8, 9], l: [10, 11, 12, 13, 14, 15, 16, 17]}
  action: {l_ref: [0, 1, 2, 3, 4, 5, 6, 7]}
  entry: "dpmpb.tasks.balance:make"
  period: 0.2
