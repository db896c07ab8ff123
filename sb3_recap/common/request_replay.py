"""
"The request comes first", measured without the bias of honouring it (issue 42).

Online, a request stops the unseen passive judgement: the human comes, the robot pauses, and a watching human's
takeover after the request is never seen. So the online share of "request first" counts only the takeovers that
came before. :class:`RequestReplayCallback` removes that bias: at the first request of each robot episode it replays
the episode from the request in a private copy of the env, the robot acting by its own collection policy, nothing
honoured, and the same judgement running, until a watching human would step in or the episode ends.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_recap.common.utils import episode_success
from sb3_recap.common.wrappers import InterventionWrapper

# the judgement's settings a replay copies from the training env's wrapper
JUDGEMENT_SETTINGS = ("patience", "progress_tolerance", "drift_tolerance", "progress_key")


class _AbsentHuman:
    """The human of a replay: nothing is honoured there, so it is never asked."""

    def predict(self, observation: np.ndarray, *args: Any, **kwargs: Any) -> tuple[np.ndarray, None]:
        raise RuntimeError("a request replay never calls the human")


class RequestReplayCallback(BaseCallback):
    """
    Per robot episode, the first request and the first step a watching human would take over, the latter seen
    online (before any request) or in a replay from the first request (nothing honoured). The training run is
    unchanged: a replay acts with torch's random state saved before it and restored after, in its own env.

    Needs RECAP with requests on envs whose simulator has ``get_simulation_state`` (RecapReach-v0, the Meta-World
    tasks), one action a step (``action_chunk=1``) and no ``VecNormalize``.

    :attr timing: per robot episode ``(first request step or -1, first takeover step or -1, seen, success)``: a
        step is the episode's step index at which the robot paused or the human would act; ``seen`` is ``"online"``,
        ``"replay"`` or ``""`` (no takeover).
    """

    def __init__(self, verbose: int = 0):
        super().__init__(verbose)
        self.timing: list[tuple[int, int, str, bool]] = []
        self._copy: InterventionWrapper | None = None

    def _init_callback(self) -> None:
        if getattr(self.model, "action_chunk", 1) != 1 or self.model.get_vec_normalize_env() is not None:
            raise ValueError(
                "RequestReplayCallback replays one action a step on raw observations: action_chunk=1, no VecNormalize"
            )
        self.training_env.env_method("keep_request_snapshots", True)
        n_envs = self.training_env.num_envs
        self._steps = np.zeros(n_envs, dtype=np.int64)
        self._request = np.full(n_envs, -1, dtype=np.int64)
        self._takeover = np.full(n_envs, -1, dtype=np.int64)
        self._seen = [""] * n_envs

    def _copy_env(self) -> InterventionWrapper:
        if self._copy is None:
            # the env as registered, without the wrappers around it (this InterventionWrapper among them)
            spec = dataclasses.replace(self.training_env.get_attr("spec", indices=[0])[0], additional_wrappers=())
            settings = {name: self.training_env.get_attr(name, indices=[0])[0] for name in JUDGEMENT_SETTINGS}
            self._copy = InterventionWrapper(gym.make(spec), expert=_AbsentHuman(), trigger="requests", **settings)
            self._copy.reset(seed=0)
        return self._copy

    def act(self, observation: np.ndarray) -> np.ndarray:
        """The robot's action as ``collect_rollouts`` samples it (collection guidance and noise scale)."""
        model, policy = self.model, self.model.policy
        guidance, noise_scale = policy.guidance, getattr(policy, "noise_scale", 1.0)
        if model.collection_guidance is not None:
            policy.guidance = model.collection_guidance
        policy.noise_scale = model.collection_noise_scale
        try:
            with th.no_grad():
                action = policy(th.as_tensor(observation[None], dtype=th.float32, device=model.device)).cpu().numpy()[0]
        finally:
            policy.guidance, policy.noise_scale = guidance, noise_scale
        return np.clip(action, model.action_space.low, model.action_space.high)

    def replay(self, snapshot: dict[str, Any]) -> int | None:
        """
        Play the episode on from ``snapshot`` with nothing honoured.

        :return: the steps from the request to the step a watching human would act at, or None (the episode ended
            first).
        """
        copy = self._copy_env()
        observation = copy.restore(snapshot)
        random_state = th.random.get_rng_state()
        try:
            for step in itertools.count(1):
                observation, _, terminated, truncated, info = copy.step(self.act(observation))
                if info["passive_would_take_over"]:
                    return step
                if terminated or truncated:
                    return None
        finally:
            th.random.set_rng_state(random_state)

    def _on_step(self) -> bool:
        if self.locals.get("demonstration", False):
            return True
        for index, (info, done) in enumerate(zip(self.locals["infos"], self.locals["dones"], strict=True)):
            step = int(self._steps[index])  # this step's index in its episode
            self._steps[index] += 1
            if info.get("help_requested", False) and self._request[index] < 0:
                self._request[index] = step
                if self._takeover[index] < 0:
                    snapshot = self.training_env.get_attr("request_snapshot", indices=[index])[0]
                    lead = self.replay(snapshot)
                    if lead is not None:
                        self._takeover[index], self._seen[index] = step + lead, "replay"
            elif info.get("passive_would_take_over", False) and self._takeover[index] < 0 and self._request[index] < 0:
                self._takeover[index], self._seen[index] = step + 1, "online"
            if done:
                row = (int(self._request[index]), int(self._takeover[index]), self._seen[index], episode_success(info))
                self.timing.append(row)
                self._steps[index], self._request[index], self._takeover[index] = 0, -1, -1
                self._seen[index] = ""
        return True


def request_first(timing: list[tuple[int, int, str, bool]], online_only: bool = False) -> dict[str, float]:
    """
    Over the episodes where both a request and a watching human's takeover happen: the share where the request came
    first, and the median lead (takeover step − request step; positive: the request came first).

    :param online_only: count only the takeovers seen online (the biased measure: a takeover after a request is
        never seen there), for comparison.
    """
    both = [
        (request, takeover)
        for request, takeover, seen, _ in timing
        if request >= 0 and takeover >= 0 and not (online_only and seen != "online")
    ]
    leads = np.array([takeover - request for request, takeover in both], dtype=np.float64)
    return {
        "episodes": len(timing),
        "both": len(both),
        "request_first": float(np.mean(leads > 0)) if len(both) else float("nan"),
        "median_lead": float(np.median(leads)) if len(both) else float("nan"),
        "takeover_seen_in_replay": sum(seen == "replay" for _, _, seen, _ in timing),
    }
