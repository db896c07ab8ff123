"""
Action chunks: the training targets of a chunked actor, and executing its chunks open-loop or with temporal
ensembling. Pure functions; the execution state is a pair of arrays that travels in SB3's ``predict`` ``state``.
:class:`ChunkedActing` is the algorithms' ``predict`` on them.
"""

from __future__ import annotations

import numpy as np
import torch as th

from sb3_recap.common.utils import check_choice

CHUNK_EXECUTIONS = ("open_loop", "temporal_ensemble")

ChunkState = tuple[np.ndarray, np.ndarray]


def chunk_targets(
    actions: np.ndarray, steps: np.ndarray, episode_ends: np.ndarray, horizon: int, excluded: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """
    The action chunks that start at ``steps``: each step's action and the ``horizon - 1`` executed after it.

    :param actions: every stored step's action, shape (n_steps, action_dim).
    :param steps: the chunks' first steps.
    :param episode_ends: for every stored step, the index one past its episode's last step.
    :param horizon: chunk length H >= 1.
    :param excluded: steps that may not stand in a chunk after its first (e.g. the robot held still for a human).
    :return: chunks of shape (len(steps), H, action_dim), and which of their entries are real, shape
        (len(steps), H): past an episode's end (or at an excluded step and after it) a chunk is padded with its
        last real action and those entries are marked not valid.
    """
    steps = np.asarray(steps, dtype=np.int64)
    positions = steps[:, None] + np.arange(horizon)[None, :]
    valid = positions < episode_ends[steps][:, None]
    if excluded is not None and horizon > 1:
        hit = excluded[np.minimum(positions, len(actions) - 1)] & valid
        hit[:, 0] = False  # the first step is the labelled one; whether it is usable is the labels' business
        valid &= ~np.logical_or.accumulate(hit, axis=1)
    last_valid = steps + valid.sum(axis=1) - 1
    positions = np.where(valid, positions, last_valid[:, None])
    return actions[positions], valid


def empty_chunk_state(n_envs: int, horizon: int, action_dim: int) -> ChunkState:
    """No chunk queued for any env: weighted sums of the planned actions (n_envs, H, action_dim) and their weights."""
    return np.zeros((n_envs, horizon, action_dim), dtype=np.float64), np.zeros((n_envs, horizon), dtype=np.float64)


def reset_chunk_state(state: ChunkState, envs: np.ndarray) -> ChunkState:
    """Forget the queued plans of the envs marked in ``envs`` (a new episode, or the human took over)."""
    sums, weights = state[0].copy(), state[1].copy()
    sums[envs], weights[envs] = 0.0, 0.0
    return sums, weights


def needs_new_chunk(state: ChunkState, execution: str) -> np.ndarray:
    """Which envs query the actor this step: open-loop, those whose chunk is used up; temporally ensembled, all."""
    check_choice("chunk execution", execution, CHUNK_EXECUTIONS)
    if execution == "temporal_ensemble":
        return np.ones(len(state[1]), dtype=bool)
    return state[1][:, 0] == 0


def add_chunks(state: ChunkState, chunks: np.ndarray, envs: np.ndarray, execution: str, decay: float) -> ChunkState:
    """
    Queue new chunks for the envs in ``envs`` (a boolean mask; ``chunks`` has one row per marked env).

    Open-loop, a new chunk replaces the queue. Temporally ensembled (ACT), it is added to the plans still running;
    the action executed at a step is their weighted mean, a plan made k steps earlier weighing ``exp(-decay * (H - 1
    - k))`` (the oldest plan the most, as ACT's ``w_i = exp(-m i)`` with i = 0 the oldest).
    """
    check_choice("chunk execution", execution, CHUNK_EXECUTIONS)
    sums, weights = state[0].copy(), state[1].copy()
    horizon = sums.shape[1]
    if execution == "open_loop":
        sums[envs], weights[envs] = chunks, 1.0
        return sums, weights
    plan_weights = np.exp(-decay * (horizon - 1 - np.arange(horizon)))
    sums[envs] += plan_weights[None, :, None] * chunks
    weights[envs] += plan_weights[None, :]
    return sums, weights


def pop_actions(state: ChunkState) -> tuple[np.ndarray, ChunkState]:
    """This step's action for every env (each must have one queued), and the state one step on."""
    sums, weights = state
    if np.any(weights[:, 0] == 0):
        raise RuntimeError("pop_actions: an env has no queued action; add a chunk first")
    actions = sums[:, 0] / weights[:, :1]
    shifted_sums, shifted_weights = np.zeros_like(sums), np.zeros_like(weights)
    shifted_sums[:, :-1], shifted_weights[:, :-1] = sums[:, 1:], weights[:, 1:]
    return actions, (shifted_sums, shifted_weights)


class ChunkedActing:
    """
    ``predict`` of :class:`~sb3_recap.common.episodic.EpisodicAlgorithm` with action chunks (a mixin): whole chunks
    executed, or their temporal ensemble, the plans carried in SB3's ``state``.
    """

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        The policy's action conditioned on "positive" (with ``guidance``), as SB3's ``predict``. With
        ``action_chunk`` > 1 the returned ``state`` holds the envs' queued plans: pass it back with ``episode_start``
        (as ``evaluate_policy`` does) to execute whole chunks; without it every call plans afresh.
        """
        if self.action_chunk == 1:
            return self.policy.predict(observation, state, episode_start, deterministic)
        self.policy.set_training_mode(False)
        observation_tensor, vectorized = self.policy.obs_to_tensor(observation)
        n_envs = len(observation_tensor)
        fresh = empty_chunk_state(n_envs, self.action_chunk, self.policy.action_dim)
        if state is None:
            chunk_state = fresh
        else:
            chunk_state = (np.asarray(state[0]), np.asarray(state[1]))
            if len(state) != 2 or chunk_state[0].shape != fresh[0].shape or chunk_state[1].shape != fresh[1].shape:
                raise ValueError(
                    f"state must be the (plans, weights) pair an earlier predict returned for {n_envs} observation(s), "
                    f"shapes {fresh[0].shape} and {fresh[1].shape}"
                )
        if episode_start is not None:
            chunk_state = reset_chunk_state(chunk_state, np.asarray(episode_start, dtype=bool).reshape(n_envs))
        actions, chunk_state = self._chunked_actions(observation_tensor, chunk_state, deterministic)
        actions = np.clip(actions, self.action_space.low, self.action_space.high).astype(self.action_space.dtype)
        return (actions if vectorized else actions[0]), chunk_state

    def _chunked_actions(
        self, observations: th.Tensor, state: ChunkState, deterministic: bool
    ) -> tuple[np.ndarray, ChunkState]:
        """Ask the actor for new chunks where the plans need one, then take this step's actions from the plans."""
        needed = needs_new_chunk(state, self.chunk_execution)
        if needed.any():
            with th.no_grad():
                chunks = self.policy.predict_chunk(observations[th.as_tensor(needed)], deterministic).cpu().numpy()
            state = add_chunks(state, chunks, needed, self.chunk_execution, self.temporal_ensemble_decay)
        return pop_actions(state)
