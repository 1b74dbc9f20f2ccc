"""How runs execute: resolving, training, evaluating and storing one run; executors; progress."""
