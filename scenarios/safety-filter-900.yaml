# Safety mechanisms compared at the thesis nominal case, 900 ft/s at 20 000 ft: no mechanism,
# backtracking and the predictive safety filter, for the tabular, DQN and SAC learners.
#   tabular: pure (none), qpf-backtracking (the thesis shield), filter
#   dqn:     none, backtracking (shield + the halved ε in the field), filter
#   sac:     none, filter. SAC has no backtracking: the shield picks recovery *levels* and
#            refuses Box actions, and SAC flies the elevator continuously.
# 2 backends x 8 integrations x 5 seeds = 80 runs. The filter's model is the backend's linear
# model at the trim: the plant itself on lti-thesis, JSBSim's linearisation on jsbsim.
#
# Cost: the lti-thesis half (40 runs) is about 18 CPU-minutes, most of it the ten SAC runs,
# so some 9 minutes with --workers 2 on two free cores (measured at 900 ft/s: 17.6 CPU-minutes,
# 22 minutes wall on two cores shared with other jobs):
#   flightbench run scenarios/safety-filter-900.yaml --set 'backends=[lti-thesis]' --results STORE --workers 2
# The jsbsim half costs several times that (JSBSim steps at 120 Hz).
# The protocol is a comparison of what each mechanism costs and prevents, not a converged
# learner: 20 episodes of 100 s (10 000 steps) per run; raise protocol.episodes for more.
name: safety-filter-900
description: >-
  none vs backtracking vs the predictive safety filter for tabular, DQN and SAC at 900 ft/s, 20 000 ft.
preset: benchmark         # reward weights and field gains: scenarios/config/presets.py
backends: [lti-thesis, jsbsim]
conditions:
  - {vt_fps: 900.0, h_ft: 20000.0}
task:
  safe_band_ft: 500.0
env:
  pitch_mode: direct
  thesis_corrected: false
safety:
  field: {form: thesis, k: 50000.0, rho0: 35.0}
  shield: {override: random}
  # 100 ft inside the band edge: on lti-thesis 1 ft would do (the model is the plant); on
  # jsbsim the linearisation under-predicts sustained deflections (flightbench safety-check).
  filter: {margin_ft: 100.0, penalty: 10.0}
agents:
  - name: q-learning
    kind: tabular
    params: {alpha: 0.9, gamma: 0.5, epsilon: 0.1, qpf: current}
    safety: [pure, qpf-backtracking, filter]
  - name: dqn
    kind: dqn
    params:
      learning_rate: 0.001
      gamma: 0.95
      buffer_size: 50000
      learning_starts: 1000
      batch_size: 64
      target_update_interval: 500
      exploration_schedule: linear
      exploration_fraction: 0.3
      exploration_initial_eps: 1.0
      exploration_final_eps: 0.05
      net_arch: [64, 64]
    safety: [none, backtracking, filter]
  - name: sac
    kind: sac
    params:
      learning_rate: 0.001
      gamma: 0.95
      buffer_size: 50000
      learning_starts: 500
      batch_size: 128
      tau: 0.01
      ent_coef: auto
      net_arch: [64, 64]
      normalise_actions: true
    safety: [none, filter]
protocol:
  episodes: 20
  greedy_every: 0
  greedy_last: 2
  decay_at: []
  train_seeds: [0, 1, 2, 3, 4]
  eval_seeds: [10000, 10001, 10002, 10003, 10004]
  checkpoint_every: 5
log:
  telemetry: none
