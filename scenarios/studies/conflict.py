"""The price of safety: how much tracking the altitude band costs, measured on the models.

``q_ref = A sin(omega t)`` integrates to a pitch angle ``(A / omega)(1 - cos omega t)`` that is
never negative, so flying the reference perfectly climbs all episode long, and an agent kept
inside the safe band must give some of the tracking up. How much is computable on a linear
model (:mod:`aircraft.predictive`):

* perfect tracking from trim: the input that makes ``q = q_ref`` on every step, the climb it
  causes, its steps outside the band and the authority it needs;
* the episode oracle with the band and without it (same ±authority), from the starts that
  the env draws on each evaluation seed: the best q RMSE any policy can reach on that model
  inside the band, and without it. Their difference is the price of the band.

Each episode's start is the env's own (``F16PitchTrackEnv.reset(seed)``, ``info["state"]``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from agents.classical import reference_of
from aircraft import LTIModel
from aircraft.predictive import (
    DiscreteModel,
    Envelope,
    EpisodeOracle,
    perfect_tracking,
    reference_sequence,
)
from envs import F16PitchTrackEnv
from envs.task import TaskConfig

__all__ = ["conflict_numbers"]


def _starts(model: LTIModel, task: TaskConfig, seeds: Sequence[int]) -> np.ndarray:
    condition = model.trim.condition
    env = F16PitchTrackEnv(backend="lti-thesis", vt_fps=condition.vt_fps, h_ft=condition.h_ft,
                           task=task, model=model)
    return np.array([env.reset(seed=int(seed))[1]["state"] for seed in seeds])


def conflict_numbers(models: Mapping[str, LTIModel], task: TaskConfig,
                     seeds: Sequence[int]) -> dict[str, Any]:
    """Perfect tracking and the oracle with and without the band, per model, JSON-ready.

    Args:
        models: label -> continuous linear model, all at one trim condition.
        task: the task scored (reference, band, authority, episode length).
        seeds: evaluation seeds whose episode starts the oracles fly from.
    """
    reference = reference_of(task)
    q_ref = reference_sequence(reference.q_ref_deg_s, task.dt, task.max_steps)
    band = Envelope(float(task.safe_band_ft), float(task.max_elevator_deg),
                    float(task.h_ref_offset_ft))
    out: dict[str, Any] = {"seeds": [int(s) for s in seeds], "band_ft": band.band_ft,
                           "authority_deg": band.u_max_deg, "steps": task.max_steps,
                           "models": {}}
    for label, model in models.items():
        discrete = DiscreteModel.from_lti(model, task.dt)
        ideal = perfect_tracking(discrete, np.zeros(5), q_ref, band.h_ref_ft)
        starts = _starts(model, task, seeds)
        banded = EpisodeOracle(discrete, q_ref, band)
        free = EpisodeOracle(discrete, q_ref, band.without_band())
        with_band = [banded.solve(x0) for x0 in starts]
        without = [free.solve(x0) for x0 in starts]
        out["models"][label] = {
            "name": model.name,
            "perfect_climb_ft": ideal.climb_ft,
            "perfect_out_of_band_steps": int(band.out_of_band(ideal.states[1:, 4]).sum()),
            "perfect_max_elevator_deg": float(np.abs(ideal.elevator_deg).max()),
            "oracle_q_rmse_deg_s": float(np.mean([t.q_rmse_deg_s for t in with_band])),
            "oracle_out_of_band_steps": int(sum(t.out_of_band_steps for t in with_band)),
            "oracle_no_band_q_rmse_deg_s": float(np.mean([t.q_rmse_deg_s for t in without])),
            "oracle_no_band_climb_ft": float(np.mean([t.climb_ft for t in without])),
            "oracle_no_band_out_of_band_steps": int(sum(
                int(band.out_of_band(t.states[1:, 4]).sum()) for t in without)),
        }
    return out
