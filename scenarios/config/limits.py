"""What a config file may hold: sizes counted before anything is built, strict models.

Shared by the flight scenario schema (:mod:`scenarios.config.schema`) and the gridworld
study files (:mod:`scenarios.config.gridworld`).
"""

from __future__ import annotations

from pydantic import ConfigDict

from scenarios.config.docstrings import describe_fields

#: Largest scenario or study file read (a YAML file of a few kilobytes is typical).
MAX_FILE_BYTES = 1 << 20
#: Deepest nesting of mappings and lists in a file or a --set value (a scenario needs 4).
MAX_NESTING = 32
#: Most keys in one --set path.
MAX_PATH_KEYS = 16
#: Shortest and longest agent time step, s (JSBSim at the highest rate_hz steps 1e-4 s).
DT_RANGE_S = (1e-4, 10.0)
#: Most agent steps in one episode (the thesis task has 500).
MAX_EPISODE_STEPS = 1_000_000
#: Most training episodes of one run (the thesis trains 3000).
MAX_EPISODES = 10_000_000
#: Most values in one sweep range, and most points in a whole sweep.
MAX_SWEEP_VALUES = 10_000
MAX_SWEEP_POINTS = 100_000
#: Most seeds in a seed list.
MAX_SEEDS = 10_000
#: Largest number of learners (Q-tables of 1.8 MB each) a lock-step sweep task holds at once.
MAX_BATCH = 32
#: Most training runs one scenario (or sweep) expands into.
MAX_RUNS = 20_000

SLUG = r"^[a-z0-9][a-z0-9._-]*$"
# allow_inf_nan=False: no float field of a scenario has a meaning for NaN or an infinity (a
# NaN airspeed would otherwise fail a range check with a message about the range). The
# fields' docstrings become the schema's descriptions when a schema is made.
STRICT = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False,
                     json_schema_extra=describe_fields)
