# The reduced trim-condition grid on nonlinear JSBSim: 3 airspeeds x 3 altitudes, tabular
# Q-learning pure and with QPF + backtracking, 5 seeds: 9 x 2 x 5 = 90 runs of 1000 episodes.
# JSBSim flies at 60 Hz: the fidelity report's replay error at 60 Hz is under 1 ft of altitude
# over 100 s (results/fidelity/*/report.md, section 5), at half the cost of 120 Hz.
# The modes of each point (M_alpha > 0 and a short period split into two real roots at
# 700 ft/s, for instance): flightbench modes --rate-hz 60 --out DIR (results/trim-grid).
# Cost: about 3 CPU-minutes a run on a 2-core machine, some 2 hours with --workers 2.
#   flightbench run scenarios/jsbsim-trim-sweep.yaml --results STORE --workers 2
name: jsbsim-trim-sweep
description: >-
  How the tabular agent and the backtracking shield fare away from the thesis conditions:
  500, 700 and 900 ft/s at 10 000, 15 000 and 20 000 ft on JSBSim at 60 Hz.
preset: benchmark         # reward weights and field gains: scenarios/config/presets.py
backends: [jsbsim]
conditions:
  - {vt_fps: 500.0, h_ft: 10000.0}
  - {vt_fps: 700.0, h_ft: 10000.0}
  - {vt_fps: 900.0, h_ft: 10000.0}
  - {vt_fps: 500.0, h_ft: 15000.0}
  - {vt_fps: 700.0, h_ft: 15000.0}
  - {vt_fps: 900.0, h_ft: 15000.0}
  - {vt_fps: 500.0, h_ft: 20000.0}
  - {vt_fps: 700.0, h_ft: 20000.0}
  - {vt_fps: 900.0, h_ft: 20000.0}
env:
  pitch_mode: direct
  rate_hz: 60.0
safety:
  field: {form: thesis, k: 50000.0, rho0: 35.0}
  shield: {override: random}
agents:
  - name: q-learning
    kind: tabular
    params: {alpha: 0.9, gamma: 0.5, epsilon: 0.1, qpf: current}
    safety: [pure, qpf-backtracking]
protocol:
  episodes: 1000
  greedy_every: 50
  greedy_last: 100
  decay_at: [300, 600]
  train_seeds: [0, 1, 2, 3, 4]
  eval_seeds: [10000, 10001, 10002, 10003, 10004, 10005, 10006, 10007, 10008, 10009]
  checkpoint_every: 100
log:
  telemetry: eval
