# Thesis §VI.3 (Figs. 35-37): the flight sensitivity analysis. alpha, gamma and epsilon varied
# one at a time from 0 to 1 in steps of 0.05 about the nominal (0.9, 0.5, 0.1), on the
# published LTI models at both thesis conditions, pure Q-learning, QPF and QPF + backtracking,
# 5 seeds per value, the full thesis protocol (3000 episodes). alpha starts at 0.05: at
# alpha = 0 nothing is learnt (TabularConfig requires alpha > 0).
# 62 values x 5 seeds x 3 integrations x 2 conditions = 1860 training runs in 18 lock-step
# tasks (one per condition x integration x parameter, 100-105 learners each).
# Regenerate: flightbench sweep scenarios/sweep-lti-sensitivity.yaml
#             flightbench plot --what sensitivity --out results/sensitivity
name: sweep-lti-sensitivity
description: >-
  One-at-a-time sensitivity of tabular Q-learning to alpha, gamma and epsilon on lti-thesis at
  900 ft/s @ 20 000 ft and 500 ft/s @ 10 000 ft: pure, QPF, QPF + backtracking; total reward,
  steps and cost per run, over 5 seeds.
preset: benchmark         # reward weights and field gains: scenarios/config/presets.py
backends: [lti-thesis]
conditions:
  - {vt_fps: 900.0, h_ft: 20000.0}
  - {vt_fps: 500.0, h_ft: 10000.0}
task:
  safe_band_ft: 500.0
env:
  pitch_mode: direct
  thesis_corrected: false   # the thesis's models as published
safety:
  field: {form: thesis, k: 50000.0, rho0: 35.0}
  shield: {override: random}
agents:
  - name: q-learning
    kind: tabular
    params:
      alpha: 0.9
      gamma: 0.5
      epsilon: 0.1
      qpf: current
    safety: [pure, qpf, qpf-backtracking]
protocol:
  episodes: 3000
  greedy_every: 50
  greedy_last: 300
  decay_at: [500, 1000]
  decay_factor: 0.5
  train_seeds: [0, 1, 2, 3, 4]
  eval_seeds: [10000, 10001, 10002, 10003, 10004, 10005, 10006, 10007, 10008, 10009]
log:
  telemetry: none
executor: local
sweep:
  mode: one-at-a-time
  parameters:
    - {name: alpha, range: {start: 0.05, stop: 1.0, step: 0.05}}
    - {name: gamma, range: {start: 0.0, stop: 1.0, step: 0.05}}
    - {name: epsilon, range: {start: 0.0, stop: 1.0, step: 0.05}}
  integrations: [pure, qpf, qpf-backtracking]
  seeds: [0, 1, 2, 3, 4]
