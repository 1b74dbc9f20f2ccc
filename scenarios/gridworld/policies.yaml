# Thesis §4-1-3 (Figures 4-10, 4-11, 4-13): policies on top of QPF, at the adjusted point
# (alpha, gamma) = (0.8, 0.95) the thesis chose so that softmax converges.
# backtracking: epsilon halved while U > 0, the BacktrackingShield overrides moves while
# U >= 2 (inner ring) or U rose, and charges 10 to the previous state-action pair; the
# shield is off in the greedy phase, as in the thesis.
# softmax1 / softmax2: thesis eqs. 4-1 / 4-2 with tau = 0.1, k = 10 (Table 4-2).
name: policies
kind: comparison
description: QPF with epsilon-greedy vs backtracking vs softmax1 vs softmax2, (0.8, 0.95, 0.1)
map: thesis14.txt
max_steps: 300
schedule: {n_episodes: 350, greedy_last: 50}
seeds: 20
hyper: {alpha: 0.8, gamma: 0.95, epsilon: 0.1}
collisions_after: 75
algorithms:
  - {label: qpf-epsilon-greedy, preset: qpf}
  - backtracking
  - softmax1
  - softmax2
