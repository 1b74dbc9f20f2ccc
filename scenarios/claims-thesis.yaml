# SPEC §6 claim 6 under the thesis preset: every tabular integration on the published LTI
# models at both thesis conditions, 5 seeds, the full thesis protocol (3000 episodes), trained
# on the lock-step kernel and evaluated greedily on 10 fixed seeds with the shield on and off.
# 2 conditions x 5 integrations x 5 seeds = 50 runs.
# Regenerate: flightbench run scenarios/claims-thesis.yaml
#             flightbench calibration --out results/calibration
name: claims-thesis
description: >-
  Thesis claim 6 (QPF holds altitude better than pure RL at a cost in tracking; backtracking
  keeps the aircraft inside the bounds during learning; pure RL earns the most reward) under
  the thesis preset, on lti-thesis at 900 ft/s @ 20 000 ft and 500 ft/s @ 10 000 ft.
preset: thesis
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
  checkpoint_every: 0
log:
  telemetry: none
executor: local
