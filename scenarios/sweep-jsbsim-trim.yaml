# Trim-condition grid on nonlinear JSBSim: 5 airspeeds x 3 altitudes across the F-16's
# envelope, tabular Q-learning pure, QPF and QPF + backtracking at the thesis hyperparameters,
# 5 seeds: 15 conditions x 3 x 5 = 225 ordinary runs (JSBSim runs are not lock-step batches).
# Each run is 1000 episodes of 500 JSBSim steps, a few minutes of one core: hours on a
# workstation, which is what --executor ray --address (a cluster) is for. Shipped and
# validated (every condition trims: tests/scenarios/test_sweeps.py), not run in full here.
# Run: flightbench sweep scenarios/sweep-jsbsim-trim.yaml --executor ray --address auto
name: sweep-jsbsim-trim
description: >-
  How tabular Q-learning and its potential-field integrations fare across trim conditions on
  JSBSim: 500-900 ft/s x 10 000-20 000 ft, total reward and cost per run over 5 seeds.
preset: benchmark         # reward weights and field gains: scenarios/config/presets.py
backends: [jsbsim]
conditions:
  - {vt_fps: 900.0, h_ft: 20000.0}   # replaced by the grid's points
task:
  safe_band_ft: 500.0
env:
  pitch_mode: direct
safety:
  field: {form: thesis, k: 50000.0, rho0: 35.0}
  shield: {override: random}
agents:
  - name: q-learning
    kind: tabular
    params: {alpha: 0.9, gamma: 0.5, epsilon: 0.1, qpf: current}
    safety: [pure, qpf, qpf-backtracking]
protocol:
  episodes: 1000
  greedy_every: 50
  greedy_last: 100
  decay_at: [300, 600]
  train_seeds: [0, 1, 2, 3, 4]
  eval_seeds: [10000, 10001, 10002, 10003, 10004, 10005, 10006, 10007, 10008, 10009]
  checkpoint_every: 100
log:
  telemetry: none
executor: ray
sweep:
  mode: grid
  parameters:
    - {name: vt_fps, values: [500.0, 600.0, 700.0, 800.0, 900.0]}
    - {name: h_ft, values: [10000.0, 15000.0, 20000.0]}
  integrations: [pure, qpf, qpf-backtracking]
  seeds: [0, 1, 2, 3, 4]
