# Thesis §4-1-2 (Figures 4-3 to 4-6): where the field enters the learner.
# Pure Q-learning against the reward modifier (RPF, r - U(s'): ring steps cost -2 / -3)
# and the Q-function modifier (QPF, Q(s,a) -= U(s) after each update), at the thesis's
# nominal point (Table 4-1). Regenerate: flightbench gridworld scenarios/gridworld/field-integration.yaml
name: field-integration
kind: comparison
description: pure RL vs RPF vs QPF, epsilon-greedy, (alpha, gamma, epsilon) = (0.9, 0.9, 0.1)
map: thesis14.txt
max_steps: 300
schedule: {n_episodes: 350, greedy_last: 50}   # 300 epsilon-greedy episodes, then 50 greedy
seeds: 20
hyper: {alpha: 0.9, gamma: 0.9, epsilon: 0.1}
collisions_after: 75
algorithms: [pure, rpf, qpf]
