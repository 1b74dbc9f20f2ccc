"""Reading the store back: the leaderboard, the figures and the flight telemetry."""
