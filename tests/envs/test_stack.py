"""WrapperStack: one description, the Gymnasium chain, the kernels' packs, the stored form."""

import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from envs import F16PitchTrackEnv, fused
from envs.wrappers import (
    THESIS_TABLE1,
    BacktrackingShield,
    BinSpec,
    PotentialField,
    PotentialFieldWrapper,
    PredictiveSafetyFilter,
    RewardShaping,
    TableDiscretisation,
    WrapperStack,
)

FIELD = PotentialField("khatib", k=1e4, h_safe=90.0, d0=40.0)
BINS = BinSpec((-5.0, -50.0), (5.0, 50.0), (4, 6), ("q_err", "h_err"))
STACKS = {
    "bare": WrapperStack(),
    "field": WrapperStack(field=FIELD, lookahead_s=1.5),
    "table": WrapperStack(bins=BINS),
    "rpf": WrapperStack(field=FIELD, shaping="rpf", k_shaping=0.1, shaping_gamma=0.9,
                        bins=THESIS_TABLE1),
    "shield": WrapperStack(field=PotentialField(), shield=True, u_high=3.0, penalty=2.0,
                           override="nearest", bins=BINS),
    "all": WrapperStack(field=FIELD, shaping="potential", k_shaping=0.2, shield=True,
                        bins=THESIS_TABLE1),
    "thesis-shield": WrapperStack(field=PotentialField(), shield=True, shield_in_greedy=False,
                                  bins=THESIS_TABLE1),
    "filter": WrapperStack(filter=True, filter_margin_ft=3.0, filter_penalty=1.5,
                           bins=THESIS_TABLE1),
    "filter-field": WrapperStack(filter=True, field=FIELD, shaping="rpf", k_shaping=0.1),
}


def chain(env):
    """The wrapper classes from the outermost in."""
    out = []
    while hasattr(env, "env"):
        out.append(type(env))
        env = env.env
    return out


def test_wrap_builds_only_the_asked_layers_in_the_one_order():
    make = lambda: F16PitchTrackEnv("lti-thesis")  # noqa: E731
    assert chain(STACKS["bare"].wrap(make())) == []
    assert chain(STACKS["table"].wrap(make())) == [TableDiscretisation]
    assert chain(STACKS["shield"].wrap(make())) == [
        TableDiscretisation, BacktrackingShield, PotentialFieldWrapper]
    assert chain(STACKS["all"].wrap(make())) == [
        TableDiscretisation, BacktrackingShield, RewardShaping, PotentialFieldWrapper]


def test_wrap_gives_the_hand_built_chain_step_for_step():
    field = PotentialField(k=2e4)
    stack = WrapperStack(field=field, shaping="potential", k_shaping=0.2, shield=True,
                         bins=THESIS_TABLE1)
    by_hand = TableDiscretisation(BacktrackingShield(RewardShaping(
        PotentialFieldWrapper(F16PitchTrackEnv("lti-thesis"), field), "potential", 0.2)),
        THESIS_TABLE1)
    wrapped = stack.wrap(F16PitchTrackEnv("lti-thesis"))
    actions = np.random.default_rng(3).integers(0, 11, size=200)
    for env in (by_hand, wrapped):
        env.reset(seed=11)
    for a in actions:
        one, two = by_hand.step(a), wrapped.step(a)
        np.testing.assert_equal(one[:4], two[:4])
        assert np.isfinite(one[1])
        assert one[4]["apf"] == two[4]["apf"]
        if one[2] or one[3]:
            break


@pytest.mark.parametrize("name", sorted(STACKS))
def test_stored_form_round_trips_exactly(name):
    stack = STACKS[name]
    layers = stack.to_layers()
    text = json.dumps(layers)
    back = WrapperStack.from_layers(json.loads(text))
    assert back == stack
    assert json.dumps(back.to_layers()) == text


def test_stored_form_is_each_wrapper_and_its_own_keyword_arguments():
    layers = STACKS["all"].to_layers()
    assert [layer["wrapper"] for layer in layers] == [
        "PotentialFieldWrapper", "RewardShaping", "BacktrackingShield", "TableDiscretisation"]
    env = F16PitchTrackEnv("lti-thesis")
    for layer in layers:  # what a reader without WrapperStack does with a config.json
        env = {"PotentialFieldWrapper": PotentialFieldWrapper, "RewardShaping": RewardShaping,
               "BacktrackingShield": BacktrackingShield,
               "TableDiscretisation": TableDiscretisation}[layer["wrapper"]](
            env, **layer["kwargs"])
    assert chain(env) == chain(STACKS["all"].wrap(F16PitchTrackEnv("lti-thesis")))


@pytest.mark.parametrize("layers, match", [
    ([{"wrapper": "Nope", "kwargs": {}}], "Nope"),
    ([{"wrapper": "TableDiscretisation", "kwargs": {"bins": {"lows": [0], "highs": [1],
                                                             "counts": [2]}}},
      {"wrapper": "BacktrackingShield",
       "kwargs": {"u_high": 1.0, "penalty": 0.0, "override": "random"}}], "order"),
    ([{"wrapper": "RewardShaping", "kwargs": {"mode": "rpf", "k": 1.0}}], "gamma"),
    ([{"wrapper": "PotentialFieldWrapper", "kwargs": {"field": {}, "lookahead_s": 1.0}},
      {"wrapper": "PredictiveSafetyFilter", "kwargs": {"margin_ft": 1.0, "penalty": 0.0}}],
     "order"),
    ([{"wrapper": "PredictiveSafetyFilter", "kwargs": {"margin_ft": 1.0}}], "penalty"),
    ([{"wrapper": "PredictiveSafetyFilter", "kwargs": {"margin_ft": -1.0, "penalty": 0.0}}],
     "filter_margin_ft"),
    ([{"wrapper": "BacktrackingShield",
       "kwargs": {"u_high": -1.0, "penalty": 0.0, "override": "random"}}], "u_high"),
])
def test_from_layers_refuses_what_no_runner_wrote(layers, match):
    with pytest.raises(ValueError, match=match):
        WrapperStack.from_layers(layers)


def test_a_shield_off_in_greedy_episodes_is_a_flag_of_the_shield_layer():
    stack = STACKS["thesis-shield"]
    (shield,) = [layer for layer in stack.to_layers() if layer["wrapper"] == "BacktrackingShield"]
    assert shield["kwargs"]["in_greedy"] is False
    assert stack.packed().params.shield_in_greedy is False
    wrapped = stack.wrap(F16PitchTrackEnv("lti-thesis"))
    assert wrapped.env.in_greedy is False and wrapped.env.enabled


def test_a_shield_that_acts_in_every_episode_stores_the_form_written_before_the_flag():
    # config.json files written before in_greedy existed must read back and compare unchanged
    stored = [{"wrapper": "BacktrackingShield",
               "kwargs": {"u_high": 3.0, "penalty": 2.0, "override": "nearest"}}]
    stack = WrapperStack.from_layers(stored)
    assert stack.shield and stack.shield_in_greedy
    assert stack.to_layers() == stored


def test_from_layers_refuses_a_shield_flag_that_is_not_a_bool():
    layers = [{"wrapper": "BacktrackingShield", "kwargs": {
        "u_high": 1.0, "penalty": 0.0, "override": "random", "in_greedy": "no"}}]
    with pytest.raises(ValueError, match="shield_in_greedy"):
        WrapperStack.from_layers(layers)
    layers[0]["kwargs"]["in_greedy_too"] = layers[0]["kwargs"].pop("in_greedy")
    with pytest.raises(ValueError, match="optionally"):
        WrapperStack.from_layers(layers)


@pytest.mark.parametrize("name", sorted(STACKS))
def test_field_by_field_form_round_trips_exactly(name):
    stack = STACKS[name]
    text = json.dumps(stack.to_dict())
    back = WrapperStack.from_dict(json.loads(text))
    assert back == stack
    assert json.dumps(back.to_dict()) == text


def test_from_dict_refuses_unknown_keys_and_bad_values():
    with pytest.raises(ValueError, match="sheild"):
        WrapperStack.from_dict({"sheild": True})
    with pytest.raises(ValueError, match="u_high"):
        WrapperStack.from_dict({"shield": True, "u_high": 0})


@pytest.mark.parametrize("fields, match", [
    ({"shaping": "bogus"}, "shaping"),
    ({"override": "any"}, "override"),
    ({"u_high": 0.0}, "u_high"),
    ({"k_shaping": float("nan")}, "k_shaping"),
    ({"penalty": True}, "penalty"),
    ({"shaping_gamma": 1.5}, "shaping_gamma"),
    ({"lookahead_s": -1.0}, "lookahead_s"),
    ({"shield": 1}, "shield"),
    ({"field": {"k": 1.0}}, "field"),
    ({"bins": THESIS_TABLE1.counts}, "bins"),
])
def test_bad_fields_are_refused_naming_the_field(fields, match):
    with pytest.raises(ValueError, match=match):
        WrapperStack(**fields)


def test_packed_is_what_the_kernels_read():
    packed = STACKS["shield"].packed()
    assert packed.params.shaping == fused.SHAPING_OFF
    assert packed.params.override == fused.OVERRIDE_NEAREST
    assert (packed.params.shield, packed.params.u_high, packed.params.penalty) == (True, 3.0, 2.0)
    assert packed.field == PotentialField().params
    np.testing.assert_array_equal(packed.bins.counts, BINS.counts)
    bare = WrapperStack().packed()
    assert bare.bins is None and bare.field == PotentialField().params
    assert STACKS["all"].packed().params.shaping == fused.SHAPING_POTENTIAL


def test_the_filter_sits_nearest_the_env_and_stores_its_own_keyword_arguments():
    layers = STACKS["filter-field"].to_layers()
    assert [layer["wrapper"] for layer in layers] == [
        "PredictiveSafetyFilter", "PotentialFieldWrapper", "RewardShaping"]
    assert layers[0]["kwargs"] == {"margin_ft": 1.0, "penalty": 10.0}
    env = STACKS["filter"].wrap(F16PitchTrackEnv("lti-thesis"))
    assert chain(env) == [TableDiscretisation, PredictiveSafetyFilter]
    assert env.env.margin_ft == 3.0 and env.env.penalty == 1.5


def test_configs_stored_before_the_filter_read_back_unchanged():
    # The form every stack without a filter has always been stored in (no filter key).
    stored = [{"wrapper": "PotentialFieldWrapper",
               "kwargs": {"field": {"form": "thesis", "k": 1.0}, "lookahead_s": 1.0}},
              {"wrapper": "BacktrackingShield",
               "kwargs": {"u_high": 2.0, "penalty": 10.0, "override": "random"}}]
    stack = WrapperStack.from_layers(stored)
    assert stack.filter is False
    back = stack.to_layers()
    assert [layer["wrapper"] for layer in back] == ["PotentialFieldWrapper", "BacktrackingShield"]
    assert back[1] == stored[1]
    for name in ("bare", "all", "thesis-shield"):
        assert "PredictiveSafetyFilter" not in json.dumps(STACKS[name].to_layers())


@pytest.mark.parametrize("continuous", [False, True])
def test_the_env_checker_passes_on_the_filtered_stack(continuous):
    stack = STACKS["filter"] if not continuous else WrapperStack(filter=True)
    env = stack.wrap(gym.make("flightbench/F16PitchTrack-v0", backend="lti-thesis",
                              continuous=continuous, task={"duration_s": 2.0}))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    # check_env always notes that it was handed a wrapped env; any other warning fails
    messages = [str(w.message) for w in caught]
    assert [m for m in messages if "has a wrapper applied to it" not in m] == []


def test_the_kernels_refuse_a_stack_with_the_filter():
    with pytest.raises(ValueError, match="lock-step kernels cannot run"):
        STACKS["filter"].packed()
