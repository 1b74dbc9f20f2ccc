"""Safety wrappers for the flight tasks, each with one concern.

Stack them in this order (each reads what the one below publishes in ``info``)::

    env = TableDiscretisation(                   # Box observation -> Q-table index
        BacktrackingShield(                      # overrides actions on "apf"
            RewardShaping(                       # shapes the reward with "apf"
                PotentialFieldWrapper(base_env)  # publishes "apf" and "apf_per_action"
            )
        )
    )

They are generic: any env whose ``info`` carries ``"cost"``, ``"h_err_ft"`` and
``"termination"``, and whose ``unwrapped`` offers ``action_levels_deg``,
``recovery_actions()`` and optionally ``predict_h_err(horizon_s)``, works with them.

:class:`PredictiveSafetyFilter` is the model-based alternative to the shield (use one or the
other): it needs ``info["state"]`` and ``unwrapped.linear_model()``, takes Discrete and Box
actions, and reports in ``info["filter"]`` (:mod:`envs.wrappers.filter`). In a
:class:`WrapperStack` it sits nearest the base env. :mod:`envs.wrappers.mechanism` finds
either layer in a stack and reads either record.
"""

from envs.wrappers.discretise import THESIS_TABLE1, BinSpec, TableDiscretisation
from envs.wrappers.filter import DEFAULT_FILTER_MARGIN_FT, PredictiveSafetyFilter
from envs.wrappers.potential import (
    DEFAULT_LOOKAHEAD_S,
    PotentialField,
    PotentialFieldWrapper,
    khatib_field,
    thesis_field,
)
from envs.wrappers.shaping import RewardShaping
from envs.wrappers.shield import (
    DEFAULT_PENALTY,
    DEFAULT_U_HIGH,
    OVERRIDES,
    BacktrackingShield,
)
from envs.wrappers.stack import WrapperStack

__all__ = [
    "DEFAULT_LOOKAHEAD_S",
    "DEFAULT_FILTER_MARGIN_FT",
    "DEFAULT_PENALTY",
    "DEFAULT_U_HIGH",
    "OVERRIDES",
    "THESIS_TABLE1",
    "BacktrackingShield",
    "BinSpec",
    "PotentialField",
    "PotentialFieldWrapper",
    "PredictiveSafetyFilter",
    "RewardShaping",
    "TableDiscretisation",
    "WrapperStack",
    "khatib_field",
    "thesis_field",
]
