# Calibration of the benchmark preset: The backtracking shield's threshold u_high (U(70 ft) = 10.2, U(250) = 30.2, U(500) = 35.3, ceiling 40.8).
# One value at a time about the preset's values, on lti-thesis at both thesis conditions,
# 5 seeds, the full thesis protocol (3000 episodes), on the lock-step kernel.
# Regenerate: flightbench sweep scenarios/calibration-shield.yaml
#             flightbench calibration --out results/calibration
name: calibration-shield
description: >-
  Calibration sweep of u_high (qpf-backtracking; the shield penalty on the proposed and on the previous pair) on lti-thesis at 900 ft/s @ 20 000 ft and
  500 ft/s @ 10 000 ft: final greedy q and h RMSE, training cost and failure rate, return.
preset: benchmark         # swept about the preset's values (scenarios/config/presets.py)
backends: [lti-thesis]
conditions:
  - {vt_fps: 900.0, h_ft: 20000.0}
  - {vt_fps: 500.0, h_ft: 10000.0}
env:
  pitch_mode: direct
  thesis_corrected: false   # the thesis's models as published
agents:
  - name: q-learning
    kind: tabular
    params:
      alpha: 0.9
      gamma: 0.5
      epsilon: 0.1
      qpf: current
      penalty_target: proposed  # the penalty on the vetoed proposal
    safety: [pure]
  - name: q-learning-previous   # the thesis's Algorithm 2: the penalty on the previous pair
    kind: tabular
    params:
      alpha: 0.9
      gamma: 0.5
      epsilon: 0.1
      qpf: current
      penalty_target: previous
    safety: [pure]
protocol:
  episodes: 3000
  greedy_every: 50
  greedy_last: 300
  decay_at: [500, 1000]
  decay_factor: 0.5
  train_seeds: [0, 1, 2, 3, 4]
log:
  telemetry: none
executor: local
sweep:
  mode: one-at-a-time
  parameters:
    - {name: u_high, values: [5.0, 10.2, 20.0, 30.2, 35.3, 40.0]}
  integrations: [qpf-backtracking]
  seeds: [0, 1, 2, 3, 4]
