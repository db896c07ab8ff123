"""Many robots, few humans: a VecEnv wrapper that queues the robots' help requests for ``n_humans`` experts."""

from __future__ import annotations

import heapq
from typing import Any

from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

from sb3_recap.common.utils import check_int, episode_success
from sb3_recap.common.wrappers import InterventionWrapper


class Fleet(VecEnvWrapper):
    """
    N robots (the sub-envs, each in an ``InterventionWrapper(trigger="requests")``) share ``n_humans`` experts.

    A help request (``env_method("request_help", reason, priority=u, indices=[i])``, as RECAP sends it) puts the
    robot on hold and into a queue, served highest priority (uncertainty) first; a robot waiting for a human stays
    paused (or goes on acting, with its wrapper's ``act_while_waiting``). A human is busy from being granted to a
    robot until that robot's takeover ends (or its episode does).
    Works with DummyVecEnv and SubprocVecEnv: everything goes through ``env_method``.

    ``info`` gains ``waiting_for_human``. :meth:`statistics` reports robots per human, waiting steps, the human
    utilisation, and throughput (successes per 1,000 env steps).

    :param venv: the robots.
    :param n_humans: number of humans, >= 1.
    """

    def __init__(self, venv: VecEnv, n_humans: int):
        super().__init__(venv)
        check_int("n_humans", n_humans)
        if not all(venv.env_is_wrapped(InterventionWrapper)):
            raise ValueError("every robot of a Fleet must be wrapped in InterventionWrapper(trigger='requests')")
        if any(trigger != "requests" for trigger in venv.get_attr("trigger")):
            raise ValueError("a Fleet's robots ask for help: their InterventionWrapper needs trigger='requests'")
        self.n_humans = int(n_humans)
        self._queue: list[tuple[float, int, int]] = []  # (-priority, arrival, robot)
        self._arrivals = 0
        self._served: set[int] = set()
        self.steps = 0
        self.waiting_steps = 0
        self.busy_human_steps = 0
        self.requests = 0
        self.successes = 0
        self.episodes = 0

    @property
    def free_humans(self) -> int:
        return self.n_humans - len(self._served)

    @property
    def waiting_robots(self) -> list[int]:
        """The robots whose request waits for a human, in the order they would be served."""
        return [robot for _, _, robot in sorted(self._queue)]

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list[Any]:
        if method_name != "request_help":
            return self.venv.env_method(method_name, *method_args, indices=indices, **method_kwargs)
        robots = self._get_indices(indices)
        priority = float(method_kwargs.pop("priority", 0.0))
        method_kwargs["defer"] = True
        accepted = self.venv.env_method("request_help", *method_args, indices=robots, **method_kwargs)
        for robot, ok in zip(robots, accepted, strict=True):
            if ok:
                heapq.heappush(self._queue, (-priority, self._arrivals, int(robot)))
                self._arrivals += 1
                self.requests += 1
        self._assign_humans()
        return accepted

    def _assign_humans(self) -> None:
        while self.free_humans > 0 and self._queue:
            _, _, robot = heapq.heappop(self._queue)
            self.venv.env_method("grant_human", indices=[robot])
            self._served.add(robot)

    def reset(self):
        self._queue.clear()
        self._served.clear()
        return self.venv.reset()

    def step_wait(self) -> VecEnvStepReturn:
        observations, rewards, dones, infos = self.venv.step_wait()
        self.steps += self.num_envs
        self.busy_human_steps += len(self._served)
        waiting = {robot for _, _, robot in self._queue}  # the set only: no need to sort the queue every step
        self.waiting_steps += len(waiting)
        for robot, info in enumerate(infos):
            info["waiting_for_human"] = robot in waiting
            if dones[robot]:
                self.episodes += 1
                self.successes += int(episode_success(info))
            if robot in self._served and (info.get("human_released") or dones[robot]):
                self._served.discard(robot)
        if any(dones[robot] for robot in waiting):
            # an episode that ended while waiting has no request left: its wrapper reset to robot control
            self._queue = [entry for entry in self._queue if not dones[entry[2]]]
            heapq.heapify(self._queue)
        self._assign_humans()
        return observations, rewards, dones, infos

    def statistics(self) -> dict[str, float]:
        """Robots per human, waiting, utilisation and throughput since the fleet was made."""
        return {
            "robots_per_human": self.num_envs / self.n_humans,
            "requests": self.requests,
            "waiting_steps": self.waiting_steps,
            "waiting_steps_per_request": self.waiting_steps / self.requests if self.requests else 0.0,
            "human_utilisation": self.busy_human_steps / (self.n_humans * max(self.steps // self.num_envs, 1)),
            "successes_per_1k_steps": 1000.0 * self.successes / max(self.steps, 1),
            "success_rate": self.successes / self.episodes if self.episodes else float("nan"),
        }
