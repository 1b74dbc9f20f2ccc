"""Studies beside the run grid: model fidelity, the thesis gridworld, sweeps and baselines."""
