"""The grouped constructor keywords (sb3_recap.common.argument_groups) and how RECAP and HG-DAgger take them."""

import inspect

import pytest

import sb3_recap  # noqa: F401
from sb3_recap import RECAP, HGDAgger
from sb3_recap.common.argument_groups import group_arguments, merge_group
from sb3_recap.envs import ReachExpert
from sb3_recap.recap.critics import DEFAULT_CRITIC_NET_ARCH

ALGORITHMS = [RECAP, HGDAgger]


def build(algorithm, **kwargs):
    return algorithm("MlpPolicy", "RecapReach-v0", expert=ReachExpert(), seed=0, **kwargs)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_the_constructor_is_lean(algorithm):
    """The issue's bar: at most 30 keywords (SB3's PPO has 26), the rest in groups."""
    parameters = [name for name in inspect.signature(algorithm.__init__).parameters if name != "self"]
    assert len(parameters) <= 30
    assert set(algorithm.argument_groups) <= set(parameters)
    grouped = {key for keys in algorithm.argument_groups.values() for key in keys}
    assert not grouped & set(parameters)  # a knob is set in one place


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_each_key_is_the_attribute_of_its_name_with_its_default(algorithm):
    model = build(algorithm)
    for keys in algorithm.argument_groups.values():
        for key, default in keys.items():
            if key == "critic_net_arch":  # None: the critics' default layers
                assert model.critic_net_arch == list(DEFAULT_CRITIC_NET_ARCH)
                continue
            assert getattr(model, key) == default, key


@pytest.mark.parametrize(
    "algorithm, group, key, value",
    [
        (RECAP, "critic_kwargs", "n_critics", 3),
        (RECAP, "labeling_kwargs", "min_advantage", 0.0),
        (RECAP, "request_kwargs", "request_on", "risk"),
        (RECAP, "fit_kwargs", "final_policy_epochs", 240.0),
        (RECAP, "acting_kwargs", "guidance", 2.0),
        (HGDAgger, "fit_kwargs", "policy_ema_decay", 0.0),
        (HGDAgger, "acting_kwargs", "action_chunk", 2),
    ],
)
def test_a_key_given_in_its_group_sets_it_and_leaves_the_others(algorithm, group, key, value):
    model = build(algorithm, **{group: {key: value}})
    assert getattr(model, key) == value
    for other, default in algorithm.argument_groups[group].items():
        if other not in (key, "critic_net_arch"):
            assert getattr(model, other) == default


@pytest.mark.parametrize(
    "algorithm, group, key",
    [
        (RECAP, "critic_kwargs", "n_critic"),  # a typo
        (RECAP, "fit_kwargs", "n_critics"),  # another group's key
        (HGDAgger, "fit_kwargs", "indicator_dropout"),  # RECAP's: HG-DAgger has no indicator to drop
        (HGDAgger, "acting_kwargs", "guidance"),
    ],
)
def test_a_key_the_group_does_not_have_names_the_group_and_its_keys(algorithm, group, key):
    with pytest.raises(ValueError, match=rf"{algorithm.__name__}'s {group} has no key '{key}'; its keys: .*"):
        build(algorithm, **{group: {key: 1}})


def test_a_group_that_is_not_a_dict_is_refused():
    with pytest.raises(ValueError, match=r"RECAP's critic_kwargs must be a dict, got 3 \(int\)"):
        build(RECAP, critic_kwargs=3)


@pytest.mark.parametrize("bad, message", [({"n_critics": 0}, "n_critics"), ({"failure_margin": "loose"}, "failure_margin")])
def test_a_bad_value_in_a_group_is_checked_as_before(bad, message):
    group = "critic_kwargs" if "n_critics" in bad else "labeling_kwargs"
    with pytest.raises(ValueError, match=message):
        build(RECAP, **{group: bad})


def test_a_flat_key_is_not_a_keyword():
    with pytest.raises(TypeError, match="n_critics"):
        build(RECAP, n_critics=3)


def test_group_arguments_moves_each_key_into_its_group():
    flat = {"n_critics": 3, "guidance": 2.0, "labeling": "failure_point", "min_advantage": 0.0, "seed": 1}
    assert group_arguments(RECAP, flat) == {
        "labeling": "failure_point",
        "seed": 1,
        "critic_kwargs": {"n_critics": 3},
        "acting_kwargs": {"guidance": 2.0},
        "labeling_kwargs": {"min_advantage": 0.0},
    }
    assert group_arguments(RECAP, {"critic_kwargs": {"n_bins": 51}, "n_critics": 3})["critic_kwargs"] == {
        "n_bins": 51,
        "n_critics": 3,
    }
    assert group_arguments(HGDAgger, {"guidance": 2.0}) == {"guidance": 2.0}  # not HG-DAgger's: its constructor says so
    assert group_arguments(dict, {"n_critics": 3}) == {"n_critics": 3}  # a class without groups (SB3's SAC)


def test_group_arguments_refuses_a_key_given_twice_unless_the_flat_one_wins():
    both = {"critic_kwargs": {"n_critics": 5}, "n_critics": 3}
    with pytest.raises(ValueError, match="'n_critics' given twice: on its own and in critic_kwargs"):
        group_arguments(RECAP, both)
    assert group_arguments(RECAP, both, flat_wins=True)["critic_kwargs"] == {"n_critics": 3}


def test_grouped_and_flat_settings_build_the_same_model():
    flat = {"n_critics": 2, "critic_gradient_steps": 5, "policy_gradient_steps": 5, "policy_epochs": None, "n_steps": 200}
    grouped = build(RECAP, **group_arguments(RECAP, flat))
    explicit = build(
        RECAP,
        n_steps=200,
        policy_epochs=None,
        critic_kwargs=dict(n_critics=2, critic_gradient_steps=5),
        fit_kwargs=dict(policy_gradient_steps=5),
    )
    for key in ("n_critics", "critic_gradient_steps", "policy_gradient_steps", "policy_epochs", "n_steps"):
        assert getattr(grouped, key) == getattr(explicit, key)


def test_merge_group_leaves_the_defaults_alone():
    defaults = {"a": 1, "b": 2}
    assert merge_group("X", "x_kwargs", {"b": 3}, defaults) == {"a": 1, "b": 3}
    assert defaults == {"a": 1, "b": 2}
    assert merge_group("X", "x_kwargs", None, defaults) == defaults
