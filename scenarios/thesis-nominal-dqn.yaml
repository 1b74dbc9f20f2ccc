# Thesis nominal case, 900 ft/s at 20 000 ft with DQN (stable-baselines3) instead of the Q-table, on the
# continuous observation: no safety, reward shaping, Q-value modifier, the shield, and the shield
# with backtracking's halved ε in the field. 3 backends x 5 integrations x 5 seeds = 75 runs.
name: thesis-nominal-dqn
description: >-
  DQN on the thesis nominal case, 900 ft/s at 20 000 ft: none, potential-based shaping, Q-modifier, shield, backtracking.
preset: benchmark         # reward weights and field gains: scenarios/config/presets.py
backends: [lti-thesis, lti-jsbsim, jsbsim]
conditions:
  - {vt_fps: 900.0, h_ft: 20000.0}
task:
  safe_band_ft: 500.0
env:
  pitch_mode: direct
  thesis_corrected: false
safety:
  field: {form: thesis, k: 50000.0, rho0: 35.0}
  dqn_shaping: potential    # keeps the optimal policy (Ng et al. 1999)
  potential_k: 0.1
  shield: {override: random}
agents:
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
    safety: [none, shaping, q-modifier, shield, backtracking]
# 1000 episodes (500 000 steps) per run: a replay learner needs fewer episodes than the
# Q-table, and the thesis protocol's 3000 would take days on JSBSim for 75 runs.
protocol:
  episodes: 1000
  greedy_every: 50
  greedy_last: 100
  decay_at: []
  train_seeds: [0, 1, 2, 3, 4]
  eval_seeds: [10000, 10001, 10002, 10003, 10004, 10005, 10006, 10007, 10008, 10009]
  checkpoint_every: 100
log:
  telemetry: eval
