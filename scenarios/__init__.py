"""Scenario files, the runner, the results store, the leaderboard and the ``flightbench`` CLI."""
