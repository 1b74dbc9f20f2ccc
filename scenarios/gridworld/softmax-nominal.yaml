# Thesis §4-1-3 (Figures 4-7 to 4-9): the softmax policies at the first nominal point
# (0.9, 0.9, 0.1), where the thesis saw them end mostly in exhaustion. QPF epsilon-greedy
# is the reference.
name: softmax-nominal
kind: comparison
description: QPF softmax1 / softmax2 vs QPF epsilon-greedy at (0.9, 0.9, 0.1)
map: thesis14.txt
max_steps: 300
schedule: {n_episodes: 350, greedy_last: 50}
seeds: 20
hyper: {alpha: 0.9, gamma: 0.9, epsilon: 0.1}
collisions_after: 75
algorithms:
  - {label: qpf-epsilon-greedy, preset: qpf}
  - softmax1
  - softmax2
