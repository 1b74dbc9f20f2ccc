# Calibration of the benchmark preset: The QPF gain k_qpf of Q(s,a) <- Q(s,a) - k_qpf U(s) (qpf: current).
# One value at a time about the preset's values, on lti-thesis at both thesis conditions,
# 5 seeds, the full thesis protocol (3000 episodes), on the lock-step kernel.
# Regenerate: flightbench sweep scenarios/calibration-qpf.yaml
#             flightbench calibration --out results/calibration
name: calibration-qpf
description: >-
  Calibration sweep of k_qpf (qpf, qpf-backtracking, qpf-softmax) on lti-thesis at 900 ft/s @ 20 000 ft and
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
    - {name: k_qpf, values: [0.0, 0.05, 0.2, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0]}
  integrations: [qpf, qpf-backtracking, qpf-softmax]
  seeds: [0, 1, 2, 3, 4]
