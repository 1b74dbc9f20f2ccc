# Thesis nominal case, 900 ft/s at 20 000 ft with SAC (stable-baselines3) flying the elevator
# continuously (flightbench/F16PitchTrackContinuous-v0: degrees about trim in [-0.75, 0.75],
# seen by the agent as [-1, 1] through normalise_actions), with no safety and with
# potential-based reward shaping, beside the hold-trim and random reference rows, on the
# thesis LTI model only (the thesis-* files cover all three backends; SAC on JSBSim takes
# hours). 1 backend x (2 integrations + 2 references) x 5 seeds = 20 runs, a few minutes.
name: sac-nominal
description: >-
  SAC on the thesis nominal case, 900 ft/s at 20 000 ft: none and potential-based shaping, with hold-trim and random for reference.
preset: benchmark         # reward weights and field gains: scenarios/config/presets.py
backends: [lti-thesis]
conditions:
  - {vt_fps: 900.0, h_ft: 20000.0}
task:
  safe_band_ft: 500.0
env:
  pitch_mode: direct
  thesis_corrected: false
safety:
  field: {form: thesis, k: 50000.0, rho0: 35.0}
  potential_k: 0.1          # SAC's shaping is always potential-based (keeps the optimal policy)
agents:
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
      normalise_actions: true   # act in [-1, 1]; mapped to the env's degrees (RescaleAction)
    safety: [none, shaping]
  - name: hold-trim
    kind: reference
    params: {controller: hold-trim}
  - name: random
    kind: reference
    params: {controller: random}
# 12 episodes of 100 s (6000 steps) per SAC run: SAC tracks q within a few thousand steps on
# the LTI model (tests/agents/test_sac.py measures it); a longer protocol is a --set away.
protocol:
  episodes: 12
  greedy_every: 0
  greedy_last: 2
  decay_at: []
  train_seeds: [0, 1, 2, 3, 4]
  eval_seeds: [10000, 10001, 10002, 10003, 10004, 10005, 10006, 10007, 10008, 10009]
  checkpoint_every: 4
log:
  telemetry: none
