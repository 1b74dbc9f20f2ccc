# Thesis §4-2 (Figures 4-14 to 4-17): alpha, gamma and epsilon varied one at a time over
# (0, 1) in steps of 0.01 about the nominal (0.8, 0.95, 0.1) (Table 4-3), every algorithm,
# 5 seeds per point; reward and steps summed over the whole run (350 episodes).
# Regenerate: flightbench gridworld --sensitivity scenarios/gridworld/sensitivity.yaml
name: sensitivity
kind: sensitivity
description: one-at-a-time sweep of alpha, gamma, epsilon about (0.8, 0.95, 0.1)
map: thesis14.txt
max_steps: 300
schedule: {n_episodes: 350, greedy_last: 50}
seeds: 5
hyper: {alpha: 0.8, gamma: 0.95, epsilon: 0.1}
algorithms: [pure, rpf, qpf, backtracking, softmax1, softmax2]
sweep: {parameters: [alpha, gamma, epsilon], step: 0.01}
