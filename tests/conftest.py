"""Shared fixtures: one trimmed JSBSim aircraft per condition and mode, reused across tests."""

from __future__ import annotations

import pytest

from aircraft import JSBSimF16, TrimCondition

NOMINAL = TrimCondition(900.0, 20000.0)
VALIDATION = TrimCondition(500.0, 10000.0)


@pytest.fixture(scope="session")
def jsbsim_nominal() -> JSBSimF16:
    return JSBSimF16(NOMINAL)
