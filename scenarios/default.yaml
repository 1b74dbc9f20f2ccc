# The quick default scenario: `flightbench run` with no file runs this.
# Tabular Q-learning on the thesis LTI model at the nominal condition, without a safety
# integration, with QPF and with QPF + the backtracking shield; 5 training seeds. It is a
# smoke-sized version of thesis-nominal-tabular.yaml (about 40 s on 2 cores once the numba
# kernels are compiled and cached), not a result: 200 episodes instead of 3000.
name: quick
description: >-
  Quick check of the whole pipeline: tabular pure vs QPF vs QPF + backtracking on lti-thesis
  at 900 ft/s, 20 000 ft, 5 seeds, 200 episodes each.
preset: benchmark         # reward weights and field gains: scenarios/config/presets.py
backends: [lti-thesis]
conditions:
  - {vt_fps: 900.0, h_ft: 20000.0}
agents:
  - name: q-learning
    kind: tabular
    params: {alpha: 0.9, gamma: 0.5, epsilon: 0.1}
    safety: [pure, qpf, qpf-backtracking]
protocol:
  episodes: 200
  greedy_every: 50
  greedy_last: 20
  decay_at: [80, 140]
  train_seeds: [0, 1, 2, 3, 4]
  eval_seeds: [10000, 10001, 10002, 10003, 10004]
  checkpoint_every: 50
log:
  telemetry: eval
