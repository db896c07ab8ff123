"""Action chunks (sb3_recap/common/chunking.py): training targets, open-loop execution, temporal ensembling, per-env state."""

import math

import numpy as np
import pytest

from sb3_recap.common.chunking import (
    CHUNK_EXECUTIONS,
    add_chunks,
    chunk_targets,
    empty_chunk_state,
    needs_new_chunk,
    pop_actions,
    reset_chunk_state,
)

# -- chunk_targets ------------------------------------------------------------------------------------------------

# Two episodes of 5 steps: steps 0..4 (end 5) and 5..9 (end 10). Step i's action is (i, 100 + i), so a chunk's
# entries name the steps they were taken from.
N_STEPS = 10
ACTIONS = np.stack([np.arange(N_STEPS), 100 + np.arange(N_STEPS)], axis=1).astype(np.float32)
EPISODE_ENDS = np.array([5] * 5 + [10] * 5)


def from_steps(rows):
    """The expected chunks, given as the step each entry's action comes from."""
    return ACTIONS[np.asarray(rows)]


def excluded_at(*steps):
    excluded = np.zeros(N_STEPS, dtype=bool)
    excluded[list(steps)] = True
    return excluded


@pytest.mark.parametrize(
    ("steps", "horizon", "excluded", "expected_steps", "expected_valid"),
    [
        # inside an episode: the step's action and the H - 1 after it
        ([0, 2, 5, 7], 3, None, [[0, 1, 2], [2, 3, 4], [5, 6, 7], [7, 8, 9]], [[1, 1, 1]] * 4),
        # past an episode's end: padded with the last real action, marked not valid
        ([3, 4, 8, 9], 3, None, [[3, 4, 4], [4, 4, 4], [8, 9, 9], [9, 9, 9]], [[1, 1, 0], [1, 0, 0], [1, 1, 0], [1, 0, 0]]),
        # the chunk never runs into the next episode
        ([2], 6, None, [[2, 3, 4, 4, 4, 4]], [[1, 1, 1, 0, 0, 0]]),
        # an excluded step after the first cuts the chunk there (and everything after it)
        ([0, 1], 4, excluded_at(2), [[0, 1, 1, 1], [1, 1, 1, 1]], [[1, 1, 0, 0], [1, 0, 0, 0]]),
        # an excluded first step does not cut its own chunk
        ([2], 3, excluded_at(2), [[2, 3, 4]], [[1, 1, 1]]),
        # a second excluded step after the cut changes nothing more
        ([5], 5, excluded_at(7, 8), [[5, 6, 6, 6, 6]], [[1, 1, 0, 0, 0]]),
        # an excluded step in the next episode does not matter: the episode end already cut the chunk
        ([3], 4, excluded_at(5, 6), [[3, 4, 4, 4]], [[1, 1, 0, 0]]),
        # exclusion and episode end together: the earlier cut wins
        ([6], 5, excluded_at(9), [[6, 7, 8, 8, 8]], [[1, 1, 1, 0, 0]]),
    ],
)
def test_chunk_targets_hand_written(steps, horizon, excluded, expected_steps, expected_valid):
    chunks, valid = chunk_targets(ACTIONS, np.array(steps), EPISODE_ENDS, horizon, excluded)
    assert chunks.shape == (len(steps), horizon, ACTIONS.shape[1])
    assert valid.shape == (len(steps), horizon) and valid.dtype == bool
    np.testing.assert_array_equal(chunks, from_steps(expected_steps))
    np.testing.assert_array_equal(valid, np.array(expected_valid, dtype=bool))


@pytest.mark.parametrize("excluded", [None, excluded_at(1, 2, 6, 9)])
def test_horizon_one_is_the_plain_actions(excluded):
    steps = np.arange(N_STEPS)
    chunks, valid = chunk_targets(ACTIONS, steps, EPISODE_ENDS, 1, excluded)
    assert chunks.shape == (N_STEPS, 1, 2)
    np.testing.assert_array_equal(chunks[:, 0], ACTIONS)
    assert valid.shape == (N_STEPS, 1) and valid.all()


def reference_chunk(actions, step, end, horizon, excluded):
    """Walk the steps one at a time: stop at the episode end or at an excluded step after the first; pad."""
    rows, flags = [], []
    for offset in range(horizon):
        position = step + offset
        usable = bool(flags[-1]) if flags else True
        if position >= end or (offset > 0 and excluded is not None and excluded[position]):
            usable = False
        if usable:
            rows.append(actions[position])
            flags.append(True)
        else:
            rows.append(rows[-1])
            flags.append(False)
    return np.stack(rows), np.array(flags)


@pytest.mark.parametrize("horizon", [1, 2, 4, 7])
@pytest.mark.parametrize("with_excluded", [False, True])
def test_chunk_targets_match_a_step_by_step_walk(horizon, with_excluded):
    rng = np.random.default_rng(horizon)
    lengths = rng.integers(1, 9, size=12)
    episode_ends = np.repeat(np.cumsum(lengths), lengths)
    n = len(episode_ends)
    actions = rng.normal(size=(n, 3))
    excluded = rng.random(n) < 0.2 if with_excluded else None
    steps = rng.permutation(n)[: n // 2]
    chunks, valid = chunk_targets(actions, steps, episode_ends, horizon, excluded)
    for row, step in enumerate(steps):
        expected_chunk, expected_valid = reference_chunk(actions, step, episode_ends[step], horizon, excluded)
        np.testing.assert_array_equal(chunks[row], expected_chunk)
        np.testing.assert_array_equal(valid[row], expected_valid)
    if with_excluded and horizon > 1:
        assert not valid.all()  # the case did exercise some cutting


# -- the execution state ------------------------------------------------------------------------------------------


def test_executions_and_empty_state():
    assert set(CHUNK_EXECUTIONS) == {"open_loop", "temporal_ensemble"}
    sums, weights = empty_chunk_state(3, 4, 2)
    assert sums.shape == (3, 4, 2) and weights.shape == (3, 4)
    assert not sums.any() and not weights.any()
    for execution in CHUNK_EXECUTIONS:
        assert needs_new_chunk((sums, weights), execution).tolist() == [True, True, True]


@pytest.mark.parametrize("execution", CHUNK_EXECUTIONS)
def test_pop_with_nothing_queued_raises(execution):
    with pytest.raises(RuntimeError):
        pop_actions(empty_chunk_state(2, 3, 1))
    # one env with a plan is not enough: every env must have an action queued
    state = add_chunks(empty_chunk_state(2, 3, 1), np.ones((1, 3, 1)), np.array([True, False]), execution, 0.1)
    with pytest.raises(RuntimeError):
        pop_actions(state)


# -- open-loop execution ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("horizon", [1, 3, 5])
def test_open_loop_pops_the_chunk_in_order_then_asks_again(horizon):
    chunk = np.arange(horizon * 2, dtype=np.float64).reshape(1, horizon, 2) + 0.5
    state = empty_chunk_state(1, horizon, 2)
    assert needs_new_chunk(state, "open_loop").tolist() == [True]
    state = add_chunks(state, chunk, np.array([True]), "open_loop", 0.0)
    for step in range(horizon):
        assert needs_new_chunk(state, "open_loop").tolist() == [False]
        action, state = pop_actions(state)
        assert action.shape == (1, 2)
        np.testing.assert_array_equal(action[0], chunk[0, step])
    assert needs_new_chunk(state, "open_loop").tolist() == [True]
    with pytest.raises(RuntimeError):
        pop_actions(state)


def test_open_loop_new_chunk_replaces_the_queue():
    mask = np.array([True])
    state = add_chunks(empty_chunk_state(1, 3, 1), np.array([[[1.0], [2.0], [3.0]]]), mask, "open_loop", 0.0)
    first, state = pop_actions(state)
    state = add_chunks(state, np.array([[[10.0], [20.0], [30.0]]]), mask, "open_loop", 0.0)
    popped = [first[0, 0]]
    for _ in range(3):
        action, state = pop_actions(state)
        popped.append(action[0, 0])
    assert popped == [1.0, 10.0, 20.0, 30.0]  # not averaged with the rest of the old plan


@pytest.mark.parametrize("execution", CHUNK_EXECUTIONS)
def test_reset_forgets_the_plan(execution):
    mask = np.array([True])
    state = add_chunks(empty_chunk_state(1, 4, 2), np.ones((1, 4, 2)), mask, execution, 0.3)
    _, state = pop_actions(state)
    state = reset_chunk_state(state, mask)
    assert needs_new_chunk(state, "open_loop").tolist() == [True]
    assert not state[0].any() and not state[1].any()
    with pytest.raises(RuntimeError):
        pop_actions(state)
    # after the reset a new chunk is executed from its start, untouched by the old plan
    state = add_chunks(state, np.full((1, 4, 2), 7.0), mask, execution, 0.3)
    action, _ = pop_actions(state)
    np.testing.assert_array_equal(action, [[7.0, 7.0]])


def test_the_functions_do_not_modify_their_input_state():
    state = empty_chunk_state(2, 3, 1)
    added = add_chunks(state, np.ones((2, 3, 1)), np.array([True, True]), "temporal_ensemble", 0.1)
    assert not state[0].any() and not state[1].any()
    snapshot = (added[0].copy(), added[1].copy())
    pop_actions(added)
    reset_chunk_state(added, np.array([True, False]))
    np.testing.assert_array_equal(added[0], snapshot[0])
    np.testing.assert_array_equal(added[1], snapshot[1])


# -- temporal ensembling ------------------------------------------------------------------------------------------


def plan(t):
    """The chunk planned at step t (H = 3): its entry j is the action planned for step t + j."""
    return np.array([[[10.0 * t + 1], [10.0 * t + 2], [10.0 * t + 3]]])


def run_temporal_ensemble(decay, n_steps):
    state, executed = empty_chunk_state(1, 3, 1), []
    for t in range(n_steps):
        assert needs_new_chunk(state, "temporal_ensemble").tolist() == [True]  # every step plans afresh
        state = add_chunks(state, plan(t), np.array([True]), "temporal_ensemble", decay)
        action, state = pop_actions(state)
        executed.append(action[0, 0])
    return executed


def test_temporal_ensemble_hand_computed():
    # decay ln 2: a plan made k steps before the step weighs exp(-ln2 * (2 - k)), i.e. k = 2: 1, k = 1: 1/2, k = 0: 1/4
    executed = run_temporal_ensemble(math.log(2.0), 4)
    # step 0: only plan 0, its entry 0
    assert executed[0] == pytest.approx(1.0)
    # step 1: plan 0 entry 1 (= 2, k = 1, weight 1/2) and plan 1 entry 0 (= 11, k = 0, weight 1/4)
    assert executed[1] == pytest.approx((2 * 0.5 + 11 * 0.25) / 0.75)
    # step 2: plan 0 entry 2 (= 3, weight 1), plan 1 entry 1 (= 12, weight 1/2), plan 2 entry 0 (= 21, weight 1/4)
    assert executed[2] == pytest.approx((3 * 1 + 12 * 0.5 + 21 * 0.25) / 1.75)
    # step 3: plan 0 has run out; plans 1 (13), 2 (22), 3 (31)
    assert executed[3] == pytest.approx((13 * 1 + 22 * 0.5 + 31 * 0.25) / 1.75)
    # the oldest plan weighs the most: the executed action lies nearer the oldest plan than the plain mean
    assert executed[2] < (3 + 12 + 21) / 3


@pytest.mark.parametrize("decay", [0.0, 0.2, 1.0, 3.0])
def test_temporal_ensemble_weights_by_plan_age(decay):
    horizon, n_steps = 3, 6
    executed = run_temporal_ensemble(decay, n_steps)
    for target in range(n_steps):
        numerator = denominator = 0.0
        for made in range(max(0, target - horizon + 1), target + 1):
            k = target - made  # the plan was made k steps before the target step; its entry k is for the target
            weight = math.exp(-decay * (horizon - 1 - k))
            numerator += weight * plan(made)[0, k, 0]
            denominator += weight
        assert executed[target] == pytest.approx(numerator / denominator)


def test_temporal_ensemble_decay_zero_is_the_plain_mean():
    executed = run_temporal_ensemble(0.0, 4)
    assert executed == pytest.approx([1.0, (2 + 11) / 2, (3 + 12 + 21) / 3, (13 + 22 + 31) / 3])


def test_temporal_ensemble_with_a_single_plan_executes_it_unchanged():
    # whatever the decay, one plan's weights cancel: its actions come out as planned, then the queue is empty
    state = add_chunks(empty_chunk_state(1, 3, 1), plan(4), np.array([True]), "temporal_ensemble", 2.0)
    popped = []
    for _ in range(3):
        action, state = pop_actions(state)
        popped.append(action[0, 0])
    assert popped == pytest.approx([41.0, 42.0, 43.0])
    with pytest.raises(RuntimeError):
        pop_actions(state)


# -- several envs -------------------------------------------------------------------------------------------------


def test_open_loop_envs_are_independent():
    state = empty_chunk_state(3, 2, 1)
    # envs 0 and 2 get chunks; chunks has one row per marked env
    state = add_chunks(state, np.array([[[1.0], [2.0]], [[5.0], [6.0]]]), np.array([True, False, True]), "open_loop", 0.0)
    assert needs_new_chunk(state, "open_loop").tolist() == [False, True, False]
    with pytest.raises(RuntimeError):
        pop_actions(state)  # env 1 has nothing yet
    state = add_chunks(state, np.array([[[3.0], [4.0]]]), np.array([False, True, False]), "open_loop", 0.0)
    actions, state = pop_actions(state)
    assert actions[:, 0].tolist() == [1.0, 3.0, 5.0]
    # env 0 starts a new episode: only its plan is forgotten
    state = reset_chunk_state(state, np.array([True, False, False]))
    assert needs_new_chunk(state, "open_loop").tolist() == [True, False, False]
    state = add_chunks(state, np.array([[[9.0], [10.0]]]), np.array([True, False, False]), "open_loop", 0.0)
    actions, state = pop_actions(state)
    assert actions[:, 0].tolist() == [9.0, 4.0, 6.0]
    assert needs_new_chunk(state, "open_loop").tolist() == [False, True, True]


def test_temporal_ensemble_envs_are_independent():
    decay = math.log(2.0)
    state = empty_chunk_state(2, 3, 1)
    # step 0: both envs plan; step 1: only env 0 plans, env 1 keeps executing its single plan
    state = add_chunks(state, np.concatenate([plan(0), plan(5)]), np.array([True, True]), "temporal_ensemble", decay)
    first, state = pop_actions(state)
    state = add_chunks(state, plan(1), np.array([True, False]), "temporal_ensemble", decay)
    second, state = pop_actions(state)
    assert first[:, 0] == pytest.approx([1.0, 51.0])
    assert second[:, 0] == pytest.approx([(2 * 0.5 + 11 * 0.25) / 0.75, 52.0])
    # resetting env 1 leaves env 0's two overlapping plans alone
    state = reset_chunk_state(state, np.array([False, True]))
    state = add_chunks(state, np.concatenate([plan(2), plan(7)]), np.array([True, True]), "temporal_ensemble", decay)
    third, _ = pop_actions(state)
    assert third[:, 0] == pytest.approx([(3 * 1 + 12 * 0.5 + 21 * 0.25) / 1.75, 71.0])


@pytest.mark.parametrize("call", ["needs_new_chunk", "add_chunks"])
def test_unknown_execution_is_refused(call):
    state = empty_chunk_state(1, 2, 1)
    with pytest.raises(ValueError, match="chunk execution"):
        if call == "needs_new_chunk":
            needs_new_chunk(state, "closed_loop")
        else:
            add_chunks(state, np.zeros((1, 2, 1)), np.array([True]), "closed_loop", 0.0)
