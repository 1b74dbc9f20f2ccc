# Trim-condition sweep across the F-16 envelope on nonlinear JSBSim: 3 airspeeds x 2
# altitudes, tabular Q-learning pure and with QPF + backtracking, 5 seeds (60 runs).
name: jsbsim-trim-sweep
description: >-
  How the tabular agent and the backtracking shield fare away from the thesis conditions:
  500, 700 and 900 ft/s at 10 000 and 20 000 ft on JSBSim.
preset: benchmark         # reward weights and field gains: scenarios/config/presets.py
backends: [jsbsim]
conditions:
  - {vt_fps: 500.0, h_ft: 10000.0}
  - {vt_fps: 700.0, h_ft: 10000.0}
  - {vt_fps: 900.0, h_ft: 10000.0}
  - {vt_fps: 500.0, h_ft: 20000.0}
  - {vt_fps: 700.0, h_ft: 20000.0}
  - {vt_fps: 900.0, h_ft: 20000.0}
safety:
  field: {form: thesis, k: 50000.0, rho0: 35.0}
  shield: {override: random}
agents:
  - name: q-learning
    kind: tabular
    params: {alpha: 0.9, gamma: 0.5, epsilon: 0.1, qpf: current}
    safety: [pure, qpf-backtracking]
protocol:
  episodes: 1000
  greedy_every: 50
  greedy_last: 100
  decay_at: [300, 600]
  train_seeds: [0, 1, 2, 3, 4]
  eval_seeds: [10000, 10001, 10002, 10003, 10004, 10005, 10006, 10007, 10008, 10009]
  checkpoint_every: 100
log:
  telemetry: eval
