"""``flightbench bench``: the speed of the aircraft models, the env stack and the learners."""
