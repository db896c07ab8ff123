"""
The per-step record: every key the human's side writes into a step's ``info``, who writes it and what it says, and
the episode buffer's field each one fills. One list for the human's wrapper (:class:`InterventionWrapper`), the
fleet (:class:`Fleet`), Ray (:class:`RayVecEnv`), the collection loop and the buffer: ``tests/test_step_info.py``
reads their sources and fails on a key that is not here.

A task's own keys are extras the base only passes on (:data:`TASK_EXTRAS`): an env without them gets NaN distances
(no oracle for the label metrics) and a passive human without the push rule.
"""

from __future__ import annotations

from typing import TypedDict

import numpy as np


class StepInfo(TypedDict, total=False):
    """
    The keys the human's side adds to a step's ``info`` (all optional: an env without a human has none).

    Written by the :class:`~sb3_recap.common.wrappers.InterventionWrapper`, every step:

    - ``intervention``: the human's action was executed.
    - ``executed_action``: the action the env received (the human's, the pause action, or the robot's).
    - ``attention``: the human watched this step.
    - ``paused``: the robot held still, waiting for the human it asked.
    - ``lapse``: the human's action was one of its lapses (ground truth the algorithms never read).
    - ``takeover``: a passive human took over on this step.
    - ``passive_would_take_over``: a watching human would have taken over here (measured, unseen, with requests).
    - ``human_released``: the human handed the robot back after this step.

    On the step a request is sent (``help_requested``, ``help_reason``) or noted in a dry run (``dry_run_request``,
    ``dry_run_reason``). By the :class:`~sb3_recap.common.fleet.Fleet`: ``waiting_for_human``, the robot is in the
    queue for a human. By :class:`~sb3_recap.common.ray_vec_env.RayVecEnv`: ``lost_episode``, the robot's actor died
    and its episode was cut short by the fault, not the task.
    """

    intervention: bool
    executed_action: np.ndarray
    attention: bool
    paused: bool
    lapse: bool
    takeover: bool
    passive_would_take_over: bool
    human_released: bool
    help_requested: bool
    help_reason: str
    dry_run_request: bool
    dry_run_reason: str
    waiting_for_human: bool
    lost_episode: bool


# the env's keys the library reads: gymnasium's and SB3's own (is_success is required at every episode's end)
ENV_KEYS = ("is_success", "TimeLimit.truncated", "terminal_observation", "episode")
# a task's own keys, read where the env has them
TASK_EXTRAS = {
    "distance": "the oracle distance to the goal (RecapReach-v0's, Meta-World's obj_to_target): the buffer's distances, "
    "for the label metrics, and the passive human's progress (InterventionWrapper(progress_key=...))",
    "disturbed": "a push hit the robot on this step (RecapReach-v0): the passive human's push rule",
}
# the episode buffer's per-step fields, each from the info key it is read from (the others: observations, rewards)
BUFFER_FIELDS = {
    "actions": "executed_action",
    "interventions": "intervention",
    "attention": "attention",
    "help_requested": "help_requested",
    "paused": "paused",
    "distances": "distance",
    "lapses": "lapse",
}
