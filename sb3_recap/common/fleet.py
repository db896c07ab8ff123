"""Many robots, few humans: a VecEnv wrapper that queues the robots' help requests for ``n_humans`` experts."""

from __future__ import annotations

import heapq
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

from sb3_recap.common.utils import check_bool, check_int, episode_success
from sb3_recap.common.wrappers import InterventionWrapper


class Fleet(VecEnvWrapper):
    """
    N robots (the sub-envs, each in an ``InterventionWrapper(trigger="requests")``) share ``n_humans`` experts.

    A help request (``env_method("request_help", reason, priority=u, indices=[i])``, as RECAP sends it) puts the
    robot on hold and into a queue, served highest priority (uncertainty) first; a robot waiting for a human stays
    paused (or goes on acting, with its wrapper's ``act_while_waiting``). A human is busy from being granted to a
    robot until that robot's takeover ends (or its episode does).
    Works with DummyVecEnv and SubprocVecEnv: everything goes through ``env_method``.

    A waiting robot's asker may send its latest priority every step (``env_method("update_request", priority=p,
    still_needed=b, indices=[i])``, as RECAP does in a fleet). By default the queue keeps the priority of the request
    and never withdraws one; ``update_priorities`` ranks the waiting robots by their latest priority instead, and
    ``allow_withdrawal`` takes back a request whose robot says it no longer needs the human (its signal fell back
    below theta), so the human goes where the need is now.

    ``info`` gains ``waiting_for_human``. :meth:`statistics` reports robots per human, waiting steps, the human
    utilisation, the withdrawn requests, and throughput (successes per 1,000 env steps).

    :param venv: the robots.
    :param n_humans: number of humans, >= 1.
    :param update_priorities: rank the waiting robots by the priority they last sent, not the one they asked with.
    :param allow_withdrawal: withdraw a waiting request when its robot's update says it is no longer needed.
    """

    def __init__(self, venv: VecEnv, n_humans: int, update_priorities: bool = False, allow_withdrawal: bool = False):
        super().__init__(venv)
        check_int("n_humans", n_humans)
        check_bool("update_priorities", update_priorities)
        check_bool("allow_withdrawal", allow_withdrawal)
        if not all(venv.env_is_wrapped(InterventionWrapper)):
            raise ValueError("every robot of a Fleet must be wrapped in InterventionWrapper(trigger='requests')")
        if any(trigger != "requests" for trigger in venv.get_attr("trigger")):
            raise ValueError("a Fleet's robots ask for help: their InterventionWrapper needs trigger='requests'")
        self.n_humans = int(n_humans)
        self.update_priorities = bool(update_priorities)
        self.allow_withdrawal = bool(allow_withdrawal)
        self._queue: list[tuple[float, int, int]] = []  # (-priority, arrival, robot)
        self._arrivals = 0
        self._served: set[int] = set()
        self.steps = 0
        self.waiting_steps = 0
        self.busy_human_steps = 0
        self.requests = 0
        self.withdrawn = 0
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
        if method_name == "update_request":
            return [self.update_request(robot, *method_args, **method_kwargs) for robot in self._get_indices(indices)]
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

    def update_request(self, robot: int, priority: float, still_needed: bool = True) -> bool:
        """
        A waiting robot's latest view of its request. Without ``update_priorities`` and ``allow_withdrawal`` it is
        ignored; a robot that is not waiting is ignored too.

        :param robot: the robot's index.
        :param priority: its latest priority (RECAP: the signal's ratio to its theta).
        :param still_needed: False when the robot no longer needs the human (its signal is below theta).
        :return: whether the queue changed.
        """
        if not np.isfinite(priority):
            raise ValueError(f"robot {robot}'s updated priority must be finite, got {priority}")
        position = next((at for at, entry in enumerate(self._queue) if entry[2] == robot), None)
        if position is None:
            return False
        if self.allow_withdrawal and not still_needed:
            self._queue.pop(position)
            heapq.heapify(self._queue)
            self.venv.env_method("withdraw_request", indices=[robot])
            self.withdrawn += 1
            return True
        if self.update_priorities:
            _, arrival, _ = self._queue[position]
            self._queue[position] = (-float(priority), arrival, robot)
            heapq.heapify(self._queue)
            return True
        return False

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
            "withdrawn_requests": self.withdrawn,
            "waiting_steps": self.waiting_steps,
            "waiting_steps_per_request": self.waiting_steps / self.requests if self.requests else 0.0,
            "human_utilisation": self.busy_human_steps / (self.n_humans * max(self.steps // self.num_envs, 1)),
            "successes_per_1k_steps": 1000.0 * self.successes / max(self.steps, 1),
            "success_rate": self.successes / self.episodes if self.episodes else float("nan"),
        }
