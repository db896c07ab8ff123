"""What the human spent on a set of episodes: takeovers, controlled and attended steps, requests, pauses."""

from __future__ import annotations

import numpy as np

from sb3_recap.common.buffers import SOURCE_ROLLOUT, EpisodeBuffer


def _ratio(numerator: int, denominator: int) -> float:
    return float(numerator) / denominator if denominator else float("nan")


def _segment_count(mask: np.ndarray, episode_starts: np.ndarray) -> int:
    """Number of runs of True in ``mask``, a run never continuing across an episode boundary."""
    mask = np.asarray(mask, dtype=bool)
    if len(mask) == 0:
        return 0
    previous = np.concatenate([[False], mask[:-1]])
    previous[np.asarray(episode_starts, dtype=np.int64)] = False
    return int(np.sum(mask & ~previous))


def human_effort(buffer: EpisodeBuffer, episodes: np.ndarray | None = None) -> dict[str, float]:
    """
    What the human spent on the given episodes (default: all robot episodes, demonstrations excluded).

    - ``interventions_per_episode``: expert-control segments per episode;
    - ``expert_steps`` and ``expert_steps_per_episode``: steps the expert controlled;
    - ``attention_steps`` and ``attention_fraction``: steps a human attended (passive: every step watched;
      requests: responding and controlling);
    - ``requests_per_episode``: accepted help requests per episode;
    - ``paused_steps``: steps the robot held still waiting for a human.

    :param buffer: the episodes.
    :param episodes: boolean mask over episodes to count.
    """
    if episodes is None:
        episodes = buffer.sources == SOURCE_ROLLOUT
    episodes = np.asarray(episodes, dtype=bool)
    steps = episodes[buffer.episode_index()] if buffer.n_steps else np.zeros(0, dtype=bool)
    n_episodes = max(int(episodes.sum()), 1)
    expert = buffer.interventions & steps
    attention = buffer.attention & steps
    return {
        "interventions_per_episode": _segment_count(expert, buffer.episode_starts) / n_episodes,
        "expert_steps": int(expert.sum()),
        "expert_steps_per_episode": float(expert.sum()) / n_episodes,
        "attention_steps": int(attention.sum()),
        "attention_fraction": _ratio(int(attention.sum()), int(steps.sum())),
        "requests_per_episode": float(np.sum(buffer.help_requested & steps)) / n_episodes,
        "paused_steps": int(np.sum(buffer.paused & steps)),
    }
