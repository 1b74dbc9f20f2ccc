# Thesis nominal case, 900 ft/s at 20 000 ft: tabular Q-learning with every potential-field integration, on the
# published LTI model, on JSBSim's linearisation and on nonlinear JSBSim.
# 3 backends x 5 integrations x 5 seeds = 75 runs of the thesis protocol (3000 episodes).
name: thesis-nominal-tabular
description: >-
  Thesis §VI nominal case, 900 ft/s at 20 000 ft. Q-learning (alpha 0.9, gamma 0.5, epsilon 0.1) on the Table-1
  discretisation: pure, RPF, QPF, QPF + backtracking, QPF + softmax2.
preset: benchmark         # reward weights and field gains: scenarios/config/presets.py
backends: [lti-thesis, lti-jsbsim, jsbsim]
conditions:
  - {vt_fps: 900.0, h_ft: 20000.0}
# The reward weights and the field gains come from the preset (scenarios/config/presets.py).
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
      qpf: current          # the thesis reads U at the state the action was taken in
      tau: 0.1
      k_softmax: 10.0
    safety: [pure, rpf, qpf, qpf-backtracking, qpf-softmax]
protocol:
  episodes: 3000
  greedy_every: 50
  greedy_last: 300
  decay_at: [500, 1000]
  decay_factor: 0.5
  train_seeds: [0, 1, 2, 3, 4]
  eval_seeds: [10000, 10001, 10002, 10003, 10004, 10005, 10006, 10007, 10008, 10009]
  checkpoint_every: 100
log:
  telemetry: eval
