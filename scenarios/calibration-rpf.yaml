# Calibration of the benchmark preset: The RPF gain rpf_k of r' = r - rpf_k U(s').
# One value at a time about the preset's values, on lti-thesis at both thesis conditions,
# 5 seeds, the full thesis protocol (3000 episodes), on the lock-step kernel.
# Regenerate: flightbench sweep scenarios/calibration-rpf.yaml
#             flightbench calibration --out results/calibration
name: calibration-rpf
description: >-
  Calibration sweep of rpf_k (rpf) on lti-thesis at 900 ft/s @ 20 000 ft and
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
    - {name: rpf_k, values: [0.0, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0]}
  integrations: [rpf]
  seeds: [0, 1, 2, 3, 4]
