"""The SB3 agent's building blocks, below its mechanisms, so each piece has one home.

- **The agent's view of the env** (:class:`AgentView`, :func:`scaled_observation`): fixed
  observation scaling (optionally the field per action, for the Q-value modifier), the
  ``info`` keys an integration needs, and the episode tallies fed to the runner's callback.
- **Episode-bounded rollouts** (:class:`EpisodeBounded`): SB3's off-policy ``learn`` ended at
  the next episode boundary, so an agent can follow a :class:`~agents.schedule.Schedule`
  episode by episode with SB3's own loop and training cadence; greedy episodes run in
  between through :func:`greedy_episode`.
- **The model's state as plain data**: torch state dicts as ``torch.save`` bytes read back
  with ``weights_only=True`` (:func:`tensor_bytes`, :func:`read_state_dicts`), the replay
  buffer's filled rows as plain arrays (:func:`buffer_state`, :func:`restore_buffer`), and the
  process's generators (Python, NumPy, torch, the action space) for a checkpoint
  (:func:`process_generators`, :func:`restore_process_generators`). SB3's own ``save``/``load``
  pickle the model's attributes (``cloudpickle`` in the zip's ``data``), so loading a planted
  file would run its code; nothing here unpickles anything but tensors.
- **What the env executed** (:func:`executed_action`): a layer that may change the agent's
  action (the shield, a safety filter) publishes ``info[key]["executed"]``; the replay buffer
  must learn that action, not the proposed one.
"""

from __future__ import annotations

import io
import numbers
import random
import re
from collections.abc import Callable, Mapping, Sequence
from copy import deepcopy
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import BaseBuffer, ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.type_aliases import RolloutReturn, TrainFreq, TrainFrequencyUnit
from stable_baselines3.common.utils import should_collect_more_steps
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs

from agents.base import (
    EpisodeMetrics,
    EpisodeTracker,
    StoredFileError,
    generator_states,
    stored_fields,
)
from agents.params import is_int
from envs.wrappers.mechanism import ACTION_RECORDS, action_record

__all__ = ["ACTION_RECORDS", "AgentView", "BUFFER_ARRAYS", "EpisodeBounded", "GENERATOR_MEMBERS",
           "ReplayRow", "ScheduledLearn", "buffer_state", "check_generator_members",
           "check_optimizer_state", "counters_of", "executed_action", "flat", "greedy_episode",
           "optional_float", "process_generators", "read_counters", "read_state_dicts",
           "restore_buffer", "restore_process_generators", "scaled_observation", "set_counters",
           "silence", "stored_number", "tensor_bytes", "torch_reason"]

#: The replay buffer's arrays (SB3's plain ``ReplayBuffer``), stored as ``buffer_<name>``.
BUFFER_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones",
                 "timeouts")
#: The checkpoint members of :func:`process_generators` (besides its ``meta`` fields).
GENERATOR_MEMBERS = ("numpy_global_keys", "torch_rng")
_ONE_STEP = TrainFreq(1, TrainFrequencyUnit.STEP)
#: One row a step is stored as in the replay buffer: the actions and rewards of its envs.
ReplayRow = tuple[np.ndarray, np.ndarray]


def executed_action(info: Mapping[str, Any]) -> Any:
    """The action the env flew, where a layer of :data:`ACTION_RECORDS` says (else ``None``)."""
    record = action_record(info)
    return None if record is None or "executed" not in record else record["executed"]


# --------------------------------------------------------------------------- rollouts


class ScheduledLearn(BaseAlgorithm):
    """What the episode-bounded SB3 algorithms share, off-policy and on-policy alike.

    ``progress_override``, when set, is the ``progress_remaining`` SB3's schedules read (from
    the agent's schedule instead of a step budget); ``_episode_ended`` says that the last
    rollout stopped at an episode boundary. Mixed in first (``class EpisodeBounded(
    ScheduledLearn, OffPolicyAlgorithm)``); the subclass's ``__init__`` sets both.
    """

    progress_override: float | None
    _episode_ended: bool

    def _setup_learn(self, *args: Any, **kwargs: Any) -> Any:
        # A learn() that ended on its step budget exactly at an episode boundary never came
        # back for the closing call; the next learn() must not stop before its first step.
        self._episode_ended = False
        return super()._setup_learn(*args, **kwargs)

    def _update_current_progress_remaining(self, num_timesteps: int, total_timesteps: int) -> None:
        if self.progress_override is None:
            super()._update_current_progress_remaining(num_timesteps, total_timesteps)
        else:
            self._current_progress_remaining = self.progress_override


class EpisodeBounded(ScheduledLearn, OffPolicyAlgorithm):
    """An SB3 off-policy algorithm whose ``learn`` can stop at an episode boundary.

    With ``stop_at_episode_end`` set, :meth:`collect_rollouts` ends a rollout early at an
    episode boundary and the next call of ``learn`` returns, so the agent can run the schedule
    episode by episode (greedy episodes in between) with SB3's own loop, training cadence and
    target updates. The gradient round of the truncated rollout still runs. With
    ``progress_override`` set, ``progress_remaining`` (what SB3's schedules read) comes from
    the agent's schedule instead of a step budget. Mixed in before the SB3 class
    (:func:`agents.sb3_generic.episode_bounded` builds ``(mixins..., EpisodeBounded, DQN)``).
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        """As the SB3 algorithm; both switches start off."""
        #: End a rollout (and ``learn``) at the next episode boundary.
        self.stop_at_episode_end = False
        #: ``progress_remaining`` set from the schedule instead of the step budget.
        self.progress_override: float | None = None
        self._episode_ended = False
        super().__init__(*args, **kwargs)

    def collect_rollouts(
        self,
        env: VecEnv,
        callback: BaseCallback,
        train_freq: TrainFreq,
        replay_buffer: ReplayBuffer,
        action_noise: ActionNoise | None = None,
        learning_starts: int = 0,
        log_interval: int | None = None,
    ) -> RolloutReturn:
        """SB3's rollout, collected one step at a time so it can end at an episode boundary."""
        if not self.stop_at_episode_end:
            return super().collect_rollouts(
                env, callback, train_freq, replay_buffer, action_noise, learning_starts,
                log_interval,
            )
        if self._episode_ended:
            # The previous rollout ended the episode and its gradient round has run: leave
            # learn() here.
            self._episode_ended = False
            return RolloutReturn(0, 0, continue_training=False)
        steps = episodes = 0
        while should_collect_more_steps(train_freq, steps, episodes):
            part = super().collect_rollouts(
                env, callback, _ONE_STEP, replay_buffer, action_noise, learning_starts,
                log_interval,
            )
            steps += 1
            episodes += part.n_episodes
            if not part.continue_training:
                return RolloutReturn(steps * env.num_envs, episodes, continue_training=False)
            if part.n_episodes > 0:
                self._episode_ended = True
                break
        return RolloutReturn(steps * env.num_envs, episodes, continue_training=True)

    # --------------------------------------------------------------- the replay buffer

    def _replay_rows(self, buffer_action: np.ndarray, reward: np.ndarray,
                     infos: list[dict[str, Any]]) -> list[ReplayRow]:
        """The rows one step is stored as, each ``(actions, rewards)`` over the ``n_envs``.

        SB3 stores one row of the proposed actions; an algorithm that replays what a layer of
        the env executed (:func:`executed_action`), or an extra penalty row, overrides this.
        """
        return [(buffer_action, reward)]

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """Store each row of :meth:`_replay_rows`, all from the step's one ``s``."""
        rows = self._replay_rows(buffer_action, reward, infos)
        if len(rows) > 1 and (self._vec_normalize_env is not None
                              or self.optimize_memory_usage):
            raise ValueError("extra replay rows need SB3's plain replay buffer without "
                             "VecNormalize and optimize_memory_usage=False")
        for index, (actions, rewards) in enumerate(rows):
            # SB3 advances _last_obs to new_obs; every row must start from the same s.
            last = None
            if index < len(rows) - 1:
                last = deepcopy(self._last_obs), deepcopy(self._last_original_obs)
            super()._store_transition(replay_buffer, actions, new_obs, rewards, dones, infos)
            if last is not None:
                self._last_obs, self._last_original_obs = last


def greedy_episode(model: OffPolicyAlgorithm, vec: DummyVecEnv) -> None:
    """One episode of the deterministic policy on the training env; nothing is learnt."""
    if model._last_obs is None:  # a schedule may open with a greedy episode
        model._last_obs = flat(vec.reset())
    obs = model._last_obs
    while True:
        action, _ = model.predict(obs, deterministic=True)
        next_obs, _, dones, _ = vec.step(action)
        obs = flat(next_obs)
        if dones.any():
            break
    # The vector env has reset itself; training continues from the new episode's start.
    model._last_obs = obs
    model._last_episode_starts = dones


def silence(model: OffPolicyAlgorithm) -> None:
    """Give the model a logger without outputs.

    Nothing is printed or written, and ``learn()`` per episode does not build a new one.
    """
    model.set_logger(Logger(folder=None, output_formats=[]))


def flat(obs: VecEnvObs) -> np.ndarray:
    """A vector env's observation, which the agent's Box view makes one array, never a dict."""
    if not isinstance(obs, np.ndarray):
        raise TypeError(f"expected the agent view's observation array, got {type(obs).__name__}")
    return obs


# --------------------------------------------------------------------------- generators


def process_generators(model: OffPolicyAlgorithm) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The process's generators a resumed run continues: ``meta`` fields and arrays.

    Python's and NumPy's global generators (SB3's replay sampling, ε draws), torch's (the
    policy's sampling, SAC's actor noise) and the action space's (SB3's warm-up actions).
    """
    np_name, np_keys, np_pos, np_has_gauss, np_gauss = np.random.get_state()
    py_version, py_state, py_gauss = random.getstate()
    meta: dict[str, Any] = {
        "numpy_global": [np_name, int(np_pos), int(np_has_gauss), float(np_gauss)],
        "python_random": [py_version, list(py_state), py_gauss],
        "action_space": model.action_space.np_random.bit_generator.state,
    }
    keys = np.asarray(np_keys)  # already the uint32 key array; typed loosely by NumPy
    return meta, {"numpy_global_keys": keys, "torch_rng": th.get_rng_state().numpy()}


def check_generator_members(arrays: Mapping[str, np.ndarray], path: Any, what: str) -> None:
    """The :func:`process_generators` arrays have their dtypes (checked before any restore)."""
    for name, dtype in (("numpy_global_keys", np.uint32), ("torch_rng", np.uint8)):
        if arrays[name].dtype != dtype or arrays[name].ndim != 1:
            raise StoredFileError(f"{path} is not a {what}: member {name!r} must be a "
                                  f"1-D {np.dtype(dtype)} array")


def restore_process_generators(model: OffPolicyAlgorithm, meta: Mapping[str, Any],
                               arrays: Mapping[str, np.ndarray], path: Any, what: str) -> None:
    """Put back what :func:`process_generators` recorded."""
    with stored_fields(path, what):
        np_name, np_pos, np_has_gauss, np_gauss = meta["numpy_global"]
        np.random.set_state((np_name, arrays["numpy_global_keys"], np_pos, np_has_gauss,
                             np_gauss))
        py_version, py_state, py_gauss = meta["python_random"]
        random.setstate((py_version, tuple(py_state), py_gauss))
        th.set_rng_state(th.from_numpy(arrays["torch_rng"]))
        model.action_space.np_random.bit_generator.state = meta["action_space"]


# --------------------------------------------------------------------------- stored state


def read_state_dicts(arrays: Mapping[str, np.ndarray], names: Sequence[str], path: Any,
                     what: str) -> dict[str, Any]:
    """The state dicts stored as :func:`tensor_bytes` members ``names`` (``weights_only``).

    Anything but tensors and plain containers (a pickled object, a class reference) is
    refused by torch's restricted unpickler before it is built.
    """
    out = {}
    for name in names:
        blob = arrays[name]
        if blob.dtype != np.uint8 or blob.ndim != 1:
            raise StoredFileError(f"{path} is not a {what}: member {name!r} must be the bytes "
                                  f"of a torch file, got dtype {blob.dtype} and shape "
                                  f"{blob.shape}")
        try:
            state = th.load(io.BytesIO(blob.tobytes()), map_location="cpu", weights_only=True)
        except Exception as exc:  # torch's UnpicklingError, RuntimeError, EOFError, ...
            raise StoredFileError(f"{path} is not a {what}: member {name!r} is not a plain "
                                  f"tensor state dict ({torch_reason(exc)})") from exc
        if not isinstance(state, dict):
            raise StoredFileError(f"{path} is not a {what}: member {name!r} holds a "
                                  f"{type(state).__name__}, expected a state dict")
        out[name] = state
    return out


def buffer_state(buffer: BaseBuffer, names: Sequence[str] = BUFFER_ARRAYS
                 ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The buffer's position (JSON-able) and its filled rows of the arrays ``names``."""
    filled = buffer.buffer_size if buffer.full else buffer.pos
    arrays = {f"buffer_{name}": getattr(buffer, name)[:filled] for name in names}
    return {"pos": int(buffer.pos), "full": bool(buffer.full)}, arrays


def restore_buffer(buffer: BaseBuffer, position: Mapping[str, Any],
                   arrays: Mapping[str, np.ndarray], path: Any, what: str,
                   names: Sequence[str] = BUFFER_ARRAYS) -> None:
    """Fill a fresh buffer with :func:`buffer_state`'s rows, after checking they fit it."""
    with stored_fields(path, what):
        pos, full = position["pos"], position["full"]
        if not (isinstance(full, bool) and is_int(pos) and 0 <= pos < buffer.buffer_size):
            raise ValueError(f"buffer position {pos!r} (full={full!r}) does not fit a buffer "
                             f"of {buffer.buffer_size} rows")
    filled = buffer.buffer_size if full else pos
    rows = {}
    for name in names:
        key, target = f"buffer_{name}", getattr(buffer, name)
        saved = arrays.get(key)
        expected = (filled, *target.shape[1:])
        if saved is None or saved.dtype != target.dtype or saved.shape != expected:
            got = "nothing" if saved is None else f"dtype {saved.dtype}, shape {saved.shape}"
            raise StoredFileError(f"{path} is not a {what}: member {key!r} must be "
                                  f"{target.dtype} of shape {expected}, got {got}")
        rows[name] = saved
    for name, saved in rows.items():
        getattr(buffer, name)[:filled] = saved
    buffer.pos, buffer.full = int(pos), full


def tensor_bytes(state: Mapping[str, Any]) -> np.ndarray:
    """A state dict as the bytes of a ``torch.save`` file, for an ``.npz`` member."""
    data = io.BytesIO()
    th.save(state, data)
    return np.frombuffer(data.getvalue(), dtype=np.uint8)


def torch_reason(exc: Exception) -> str:
    """What torch's refusal refused (its message is mostly advice on how to load anyway)."""
    refused = re.search(r"Unsupported (global: GLOBAL \S+|operand \d+)", str(exc))
    if refused is not None:
        return f"weights_only refused it: {refused.group(0)}"
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__


def check_optimizer_state(state: Mapping[str, Any], optimizer: th.optim.Optimizer) -> None:
    """Each stored moment has its parameter's shape (``load_state_dict`` does not check)."""
    params = [p for group in optimizer.param_groups for p in group["params"]]
    per_param = state["state"]
    if not isinstance(per_param, Mapping):
        raise TypeError(f"optimizer state must be a mapping, got {type(per_param).__name__}")
    for index, entry in per_param.items():
        if not (is_int(index) and 0 <= index < len(params)) or not isinstance(entry, Mapping):
            raise ValueError(f"optimizer state entry {index!r} matches no parameter")
        for key, value in entry.items():
            if not isinstance(value, th.Tensor) or (
                value.ndim > 0 and value.shape != params[index].shape
            ):
                raise ValueError(f"optimizer state {key!r} of parameter {index} must be a "
                                 f"tensor of shape {tuple(params[index].shape)}")


def stored_number(value: Any, kind: type, name: str) -> int | float:
    """A stored counter of type ``kind`` (int or float), or a ``TypeError`` naming it."""
    if kind is int and not is_int(value):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    if kind is float and (isinstance(value, bool) or not isinstance(value, numbers.Real)):
        raise TypeError(f"{name} must be a number, got {value!r}")
    return kind(value)


def optional_float(value: Any, name: str) -> float | None:
    """A stored float or null."""
    return None if value is None else float(stored_number(value, float, name))


def counters_of(model: EpisodeBounded, kinds: Mapping[str, type]) -> dict[str, Any]:
    """SB3's counters named in ``kinds`` (name -> int or float) and the progress override."""
    counters: dict[str, Any] = {name: kind(getattr(model, name)) for name, kind in
                                kinds.items()}
    progress = model.progress_override
    counters["progress_override"] = None if progress is None else float(progress)
    return counters


def read_counters(counters: Mapping[str, Any], kinds: Mapping[str, type]
                  ) -> tuple[dict[str, int | float], float | None]:
    """:func:`counters_of`'s values, each checked for its kind, and the progress override."""
    values = {name: stored_number(counters[name], kind, name) for name, kind in kinds.items()}
    return values, optional_float(counters["progress_override"], "progress_override")


def set_counters(model: EpisodeBounded, values: Mapping[str, int | float],
                 progress: float | None) -> None:
    """Put :func:`read_counters`'s values into the model."""
    for name, value in values.items():
        setattr(model, name, value)
    model.progress_override = progress


# --------------------------------------------------------------------------- the view


def scaled_observation(
    obs: Any,
    scale: np.ndarray,
    info: Mapping[str, Any] | None,
    n_apf: int,
    apf_cap: float,
) -> np.ndarray:
    """The observation SB3 sees, from the env's ``obs`` (and ``info`` when ``n_apf > 0``)."""
    x = np.asarray(obs, dtype=np.float64).reshape(-1)
    if x.shape != scale.shape:
        raise ValueError(
            f"observation of shape {x.shape} does not match obs_scale of length {scale.size}"
        )
    x = x / scale
    if n_apf == 0:
        return x.astype(np.float32)
    if info is None or "apf_per_action" not in info:
        keys = None if info is None else sorted(info)
        raise ValueError(
            "the q-modifier needs info['apf_per_action'] (U after each action, shape "
            f"({n_apf},)): wrap the env in PotentialFieldWrapper; got info keys {keys}"
        )
    u = np.asarray(info["apf_per_action"], dtype=np.float64).reshape(-1)
    if u.shape != (n_apf,) or np.isnan(u).any() or (u < 0).any():
        raise ValueError(
            f"info['apf_per_action'] must be {n_apf} values U >= 0, got {info['apf_per_action']!r}"
        )
    return np.concatenate([x, np.minimum(u, apf_cap)]).astype(np.float32)


class AgentView(gym.Wrapper[np.ndarray, Any, Any, Any]):
    """Scale the observation, append ``U_a`` if asked, and tally episodes.

    Args:
        env: a 1-D ``Box`` observation env with an ``actions`` action space.
        scale: per-entry divisors (``None``: ones).
        n_apf: append ``info["apf_per_action"]`` of this length (0: do not).
        apf_cap: upper clip of the appended ``U_a``.
        required_reset: ``info`` keys the env must publish at reset (the integration needs
            them; a missing one raises ``ValueError``).
        required_step: ``info`` keys the env must publish at every step.
        actions: the action space class the agent flies (DQN: ``Discrete``, SAC: ``Box``).
        who: the agent's name in error messages.
    """

    def __init__(
        self,
        env: gym.Env,
        scale: Sequence[float] | None,
        n_apf: int = 0,
        apf_cap: float = np.inf,
        required_reset: Sequence[str] = (),
        required_step: Sequence[str] = (),
        *,
        actions: type[gym.spaces.Space[Any]] = gym.spaces.Discrete,
        who: str = "DQN",
    ) -> None:
        """Wrap ``env`` (see the class docstring for the arguments)."""
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
            raise ValueError(f"the {who} agent needs a 1-D Box observation space, got {space}")
        if not isinstance(env.action_space, actions):
            raise ValueError(f"the {who} agent needs a {actions.__name__} action space, got "
                             f"{env.action_space}")
        n = space.shape[0]
        self.scale = np.ones(n) if scale is None else np.asarray(scale, dtype=np.float64)
        if self.scale.shape != (n,):
            raise ValueError(
                f"obs_scale has {self.scale.size} entries but the observation has {n}: give "
                "one divisor per entry (or obs_scale=None)"
            )
        self.n_apf, self.apf_cap, self.who = int(n_apf), float(apf_cap), who
        self._required_reset, self._required_step = tuple(required_reset), tuple(required_step)
        low = np.concatenate([space.low / self.scale, np.zeros(self.n_apf)])
        high = np.concatenate([space.high / self.scale, np.full(self.n_apf, self.apf_cap)])
        self.observation_space = gym.spaces.Box(
            low.astype(np.float32), high.astype(np.float32), dtype=np.float32
        )
        #: ``(episode, greedy, epsilon)`` stamped on the next episode's metrics.
        self.label: tuple[int, bool, float] = (0, False, 0.0)
        self.on_episode_end: Callable[[EpisodeMetrics], None] | None = None
        self.last_info: dict[str, Any] = {}
        self.generators_before_reset: dict[str, Any] = {}
        self._tracker: EpisodeTracker | None = None

    def _view(self, obs: Any, info: Mapping[str, Any]) -> np.ndarray:
        return scaled_observation(obs, self.scale, info, self.n_apf, self.apf_cap)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the env; the tally of the next episode starts at its first step."""
        # The generators as this reset finds them: SB3's vector env resets right after an
        # episode ends, so a checkpoint taken between episodes must replay this reset.
        self.generators_before_reset = generator_states(self.env)
        obs, info = self.env.reset(seed=seed, options=options)
        _require(info, self._required_reset, "reset", self.who)
        self._tracker = None
        self.last_info = info
        return self._view(obs, info), info

    def step(self, action: Any) -> tuple[np.ndarray, Any, bool, bool, dict[str, Any]]:
        """Step the env and record the step; a finished episode goes to ``on_episode_end``."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        _require(info, self._required_step, "step", self.who)
        if self._tracker is None:
            # Created lazily: SB3's vector env resets right after an episode ends, before the
            # agent has stamped the label of the next one.
            self._tracker = EpisodeTracker(*self.label)
        self._tracker.record(reward, info)
        self.last_info = info
        if terminated or truncated:
            metrics = self._tracker.finish(terminated, truncated, info)
            self._tracker = None
            if self.on_episode_end is not None:
                self.on_episode_end(metrics)
        return self._view(obs, info), reward, terminated, truncated, info


def _require(info: Mapping[str, Any], keys: tuple[str, ...], where: str, who: str) -> None:
    missing = [k for k in keys if k not in info]
    if missing:
        raise ValueError(
            f"the {who} integration needs info{missing} at every {where}, but the env published "
            f"keys {sorted(info)}: stack the matching envs.wrappers wrapper"
        )
