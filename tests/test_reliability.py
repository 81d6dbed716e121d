"""Bad input refused before any work, nothing changed by a refused call, no code run from files, safe saves."""

from __future__ import annotations

import argparse
import math
import os
import pathlib
import stat
import string
import subprocess
import sys
import time

import gymnasium as gym
import h5py
import minari
import numpy as np
import pytest
import torch as th
import yaml
from conftest import PENDULUM_REF, pendulum_buffers
from hypothesis import given, settings
from hypothesis import strategies as st
from minari.data_collector import EpisodeBuffer
from stable_baselines3 import SAC

from sb3_bcql import BCQL, BIQL, CQL
from sb3_bcql.common.data import DatasetError, check_new_dataset_id
from sb3_bcql.common.loading import ModelFileError, load_model
from sb3_bcql.common.reference_scores import check_reference_returns, reference_scores_and_source
from sb3_bcql.common.save_util import STALE_TEMPORARY_SECONDS, machine_tag, remove_stale_temporary_files
from sb3_bcql.datasets import build_datasets
from sb3_bcql.datasets.builder import DEFAULT_SAC_TIMESTEPS, behavior_cache_dir
from sb3_bcql.datasets.combine import combine_datasets
from sb3_bcql.datasets.d4rl_import import import_d4rl
from sb3_bcql.evaluation import OfflineEnv
from sb3_bcql.zoo import safe_config
from sb3_bcql.zoo.plots import PlotInputError, collect_curves
from sb3_bcql.zoo.safe_config import UnsafeConfigError, evaluate, load_yaml

#: an id that resolves to nothing: a check that ran after the dataset was looked up would fail on it instead
MISSING = "nowhere/pendulum/missing-v0"


# ---------------------------------------------------------------------------------------------- hyperparameters
@pytest.mark.parametrize(
    ("cls", "name", "value"),
    [
        (CQL, "cql_alpha", float("nan")),
        (CQL, "cql_alpha", -1.0),
        (CQL, "cql_alpha", "5"),
        (CQL, "cql_temperature", 0.0),
        (CQL, "cql_target_action_gap", float("inf")),
        (CQL, "cql_n_actions", 2.5),
        (CQL, "batch_size", 2.5),
        (CQL, "batch_size", 256.0),
        (CQL, "batch_size", 0),
        (CQL, "batch_size", True),
        (CQL, "learning_rate", float("nan")),
        (CQL, "learning_rate", "3e-4"),
        (CQL, "actor_learning_rate", -1e-4),
        (CQL, "ent_coef_learning_rate", 0.0),
        (CQL, "cql_clip_diff_min", float("nan")),
        (CQL, "cql_clip_diff_max", "inf"),
        (CQL, "gamma", 1.5),
        (CQL, "tau", 0.0),
        (CQL, "reward_scale", float("nan")),
        (CQL, "reward_bias", float("-inf")),
        (CQL, "ent_coef", float("nan")),
        (CQL, "ent_coef", "auto_x"),
        (CQL, "target_entropy", float("nan")),
        (CQL, "target_update_interval", 0),
        (CQL, "finite_check_freq", 1.5),
        (CQL, "seed", -1),
        (CQL, "normalize_observations", "False"),
        (CQL, "cql_lagrange", 1),
        (CQL, "clip_actions", "yes"),
        (CQL, "critic_block_rows", 64.0),
        (CQL, "use_bf16", "True"),
        (BCQL, "boundary_weight", float("nan")),
        (BCQL, "boundary_entropy_samples", 0),
        (BCQL, "generator_steps", 10.5),
        (BCQL, "generator_batch_size", 0),
        (BCQL, "reference_steps", 0),
        (BCQL, "reference_learning_rate", float("inf")),
        (BCQL, "boundary_entropy_estimator", "exact"),
        (BCQL, "boundary_entropy_margin", float("nan")),
    ],
)
def test_bad_hyperparameter_is_refused_at_construction_naming_it(cls, name, value):
    with pytest.raises(ValueError, match=f"`{name}") as error:
        cls("MlpPolicy", None, MISSING, **{name: value})
    assert not isinstance(error.value, DatasetError)  # refused before the dataset was looked up
    assert repr(value) in str(error.value) or str(value) in str(error.value)


def test_yaml_number_without_a_dot_gets_a_hint():
    with pytest.raises(ValueError, match="YAML reads 3e-4 as a string"):
        CQL("MlpPolicy", None, MISSING, learning_rate="3e-4")


def test_beta_g_is_checked_at_construction():
    with pytest.raises(ValueError, match="entropy_weight"):
        BCQL("MlpPolicy", None, MISSING, generator_kwargs={"entropy_weight": float("nan")})
    with pytest.raises(ValueError, match="a number >= 0 or 'auto'"):
        BCQL("MlpPolicy", None, MISSING, generator_kwargs={"entropy_weight": "1.0"})
    with pytest.raises(TypeError, match="generator_kwargs"):
        BCQL("MlpPolicy", None, MISSING, generator_kwargs="dict(entropy_weight=1.0)")


def test_good_values_of_every_kind_are_accepted(pendulum_random):
    model = CQL(
        "MlpPolicy",
        None,
        pendulum_random,
        batch_size=np.int64(32),  # NumPy integers are integers
        learning_rate=lambda progress: 1e-4 * progress,  # a schedule
        actor_learning_rate=None,
        ent_coef="auto_0.5",
        cql_alpha=0,  # an int is a number
        gamma=1,
        finite_check_freq=None,
        policy_kwargs={"net_arch": [16]},
    )
    assert model.batch_size == 32


@pytest.mark.parametrize(
    ("argument", "value"), [("total_timesteps", 2.5), ("total_timesteps", -1), ("log_interval", 0)]
)
def test_bad_learn_arguments_are_refused_before_any_step(pendulum_random, argument, value):
    model = CQL("MlpPolicy", None, pendulum_random, batch_size=16, policy_kwargs={"net_arch": [16]}, seed=0)
    kwargs = {"total_timesteps": 10, argument: value}
    with pytest.raises(ValueError, match=f"`{argument}`"):
        model.learn(**kwargs)
    assert model.num_timesteps == 0 and model._n_updates == 0


# ---------------------------------------------------------------------------------------------- dataset actions
@pytest.fixture(scope="module")
def wide_actions(minari_root):
    """The handmade episodes with actions five times too large for Pendulum's bounds [-2, 2]."""
    episodes = pendulum_buffers([(6, True), (5, False)])
    for episode in episodes:
        episode.actions[:] = episode.actions * 5
    return minari.create_dataset_from_buffers(
        "test/pendulum/wide-actions-v0",
        episodes,
        env=gym.make("Pendulum-v1"),
        ref_min_score=PENDULUM_REF[0],
        ref_max_score=PENDULUM_REF[1],
        author="tests",
        author_email="tests@localhost",
        code_permalink="tests",
    )


def test_actions_outside_the_bounds_are_refused_with_count_value_and_bounds(wide_actions):
    actions = np.concatenate([e["actions"] for e in wide_actions.storage.get_episodes(wide_actions.episode_indices)])
    outside = int((np.abs(actions) > 2.0).any(axis=1).sum())
    farthest = actions[np.argmax(np.abs(actions))][0]
    with pytest.raises(DatasetError) as error:
        CQL("MlpPolicy", None, wide_actions)
    message = str(error.value)
    assert f"{outside} of the {len(actions)} actions" in message
    assert f"{abs(farthest):.6g}" in message and "[-2, 2]" in message and "clip_actions=True" in message


def test_clip_actions_clips_and_warns_with_the_count(wide_actions):
    with pytest.warns(UserWarning, match="actions of dataset 'test/pendulum/wide-actions-v0' lie outside"):
        model = CQL("MlpPolicy", None, wide_actions, clip_actions=True, policy_kwargs={"net_arch": [16]})
    assert float(model.replay_buffer.actions.abs().max()) == 1.0  # scaled to [-1, 1], clipped at the bound


def test_actions_on_the_bound_up_to_rounding_are_accepted(minari_root):
    episodes = pendulum_buffers([(4, True)])
    episodes[0].actions[:] = 2.0 + 1e-6  # float rounding of an action recorded at the bound
    dataset = minari.create_dataset_from_buffers(
        "test/pendulum/on-bound-v0",
        episodes,
        env=gym.make("Pendulum-v1"),
        author="t",
        author_email="t@t",
        code_permalink="t",
    )
    CQL("MlpPolicy", None, dataset, policy_kwargs={"net_arch": [16]})


def test_refused_set_dataset_changes_nothing(pendulum_random, wide_actions, tmp_path):
    model = CQL("MlpPolicy", None, pendulum_random, batch_size=16, policy_kwargs={"net_arch": [16]}, seed=0)
    before = (model.dataset, model.dataset_id, model.ref_scores, model.ref_scores_source, model.replay_buffer)
    mean = model.policy.obs_normalizer.mean.clone()
    with pytest.raises(DatasetError, match="outside the action space's bounds"):
        model.set_dataset(wide_actions)
    assert (model.dataset, model.dataset_id, model.ref_scores, model.ref_scores_source, model.replay_buffer) == before
    assert th.equal(model.policy.obs_normalizer.mean, mean)
    model.save(tmp_path / "model")
    assert CQL.load(tmp_path / "model").dataset_id == pendulum_random.id


# ---------------------------------------------------------------------------------------------- loading
@pytest.fixture(scope="module")
def saved_models(pendulum_random, tmp_path_factory):
    folder = tmp_path_factory.mktemp("models")
    small = {"policy_kwargs": {"net_arch": [16]}, "batch_size": 16, "seed": 0}
    CQL("MlpPolicy", None, pendulum_random, **small).save(folder / "cql")
    BCQL("MlpPolicy", None, pendulum_random, reference_policy="bc", reference_steps=1, **small).save(folder / "bcql")
    SAC("MlpPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [16]}, buffer_size=10).save(folder / "sac")
    return folder


@pytest.mark.parametrize(
    ("cls", "saved", "found"),
    [(CQL, "sac", "SAC"), (CQL, "bcql", "BCQL"), (BCQL, "cql", "CQL"), (BCQL, "sac", "SAC")],
)
def test_load_of_another_algorithms_file_names_both(saved_models, cls, saved, found):
    with pytest.raises(ModelFileError, match=f"holds a {found} model, not a {cls.__name__}"):
        cls.load(saved_models / saved)


def test_load_of_its_own_file_and_of_a_file_object(saved_models):
    assert type(BCQL.load(saved_models / "bcql")) is BCQL
    with open(saved_models / "cql.zip", "rb") as file:
        assert type(CQL.load(file)) is CQL


def test_load_model_picks_the_class_of_the_file(saved_models):
    for name, cls in (("cql", CQL), ("bcql", BCQL), ("sac", SAC)):
        assert type(load_model(saved_models / name, (CQL, BCQL, SAC))) is cls
    with pytest.raises(ModelFileError, match="holds a BCQL model"):
        load_model(saved_models / "bcql", (CQL, SAC))


def test_a_saved_bcql_works_as_reference_policy(pendulum_random, saved_models):
    model = BCQL(
        "MlpPolicy",
        None,
        pendulum_random,
        reference_policy=str(saved_models / "bcql"),
        policy_kwargs={"net_arch": [16]},
    )
    reference = model._obtain_reference()
    expected = BCQL.load(saved_models / "bcql").policy
    assert all(th.equal(a, b) for a, b in zip(reference.actor.parameters(), expected.actor.parameters()))


# ---------------------------------------------------------------------------------------------- the builder
def test_builder_does_not_train_an_expert_unasked(minari_root, capsys):
    with pytest.raises(ValueError, match="--sac-steps") as error:
        build_datasets("Pendulum-v1", ["random"], n_steps=200, namespace="unasked", progress=False)
    assert "--ref-min" in str(error.value) and "--behavior-policy" in str(error.value)
    assert not (minari_root / "unasked").exists()
    # no SAC of the default recipe trained and kept
    assert not behavior_cache_dir("Pendulum-v1", DEFAULT_SAC_TIMESTEPS, 0, 5, None).exists()


def test_builder_command_line_says_it_before_any_work(minari_root):
    run = subprocess.run(
        [sys.executable, "-m", "sb3_bcql.datasets", "build", "--env", "Pendulum-v1", "--levels", "random"]
        + ["--steps", "200", "--namespace", "unasked", "--quiet"],
        capture_output=True,
        text=True,
        env={**os.environ, "MINARI_DATASETS_PATH": str(minari_root)},
        timeout=120,
    )
    assert run.returncode != 0 and "error:" in run.stderr and "--sac-steps" in run.stderr
    assert "Traceback" not in run.stderr


@pytest.mark.parametrize("ref_scores", [(10.0, 10.0), (5.0, -5.0), (0.0, float("nan"))])
def test_inverted_or_broken_reference_returns_are_refused(minari_root, ref_scores):
    with pytest.raises(ValueError, match="ref_scores"):
        build_datasets("Pendulum-v1", ["random"], n_steps=200, namespace="inverted", ref_scores=ref_scores)
    assert not (minari_root / "inverted").exists()


def test_a_measured_expert_return_below_the_random_one_is_refused(minari_root):
    # a 600-step SAC on Pendulum returns less than the random policy (measured: -1373 against -1068)
    with pytest.raises(ValueError, match="is not above the random return") as error:
        build_datasets(
            "Pendulum-v1", ["random"], n_steps=200, sac_timesteps=600, namespace="weak", eval_episodes=1,
            sac_kwargs=dict(policy_kwargs=dict(net_arch=[32, 32])), progress=False,
        )  # fmt: skip
    assert "--sac-steps" in str(error.value)
    assert not (minari_root / "weak").exists()


def test_a_dataset_with_inverted_references_gets_no_normalised_score(minari_root):
    dataset = minari.create_dataset_from_buffers(
        "test/pendulum/inverted-refs-v0",
        pendulum_buffers([(3, True)]),
        env=gym.make("Pendulum-v1"),
        ref_min_score=100.0,
        ref_max_score=-100.0,
        author="t",
        author_email="t@t",
        code_permalink="t",
    )
    with pytest.warns(UserWarning, match="not above the random return"):
        assert reference_scores_and_source(dataset) == (None, None)
    assert check_reference_returns((1, 2)) == (1.0, 2.0)


@pytest.mark.parametrize("namespace", ["../escaped", "a/../../escaped", "/tmp/escaped", "a b"])
def test_ids_leaving_the_dataset_root_are_refused_before_writing(minari_root, namespace):
    with pytest.raises(DatasetError, match="dataset id"):
        build_datasets("Pendulum-v1", ["random"], n_steps=200, namespace=namespace, ref_scores=PENDULUM_REF)
    assert not (minari_root.parent / "escaped").exists() and not pathlib.Path("/tmp/escaped").exists()


ID_PART = st.text(alphabet=string.ascii_letters + string.digits + "_-", min_size=1, max_size=8)


@settings(max_examples=200, deadline=None)
@given(parts=st.lists(ID_PART, min_size=1, max_size=3), version=st.integers(0, 99), tail=st.sampled_from(["", "\n"]))
def test_the_dataset_id_rule(parts, version, tail):
    dataset_id = "/".join(parts) + f"-v{version}" + tail
    if tail:  # anchored at the string's end: a trailing newline is no part of an id
        with pytest.raises(DatasetError, match="not a dataset id"):
            check_new_dataset_id(dataset_id)
    else:
        folder = check_new_dataset_id(dataset_id)
        assert folder.name == f"{parts[-1]}-v{version}" and "\n" not in str(folder)


@settings(max_examples=200, deadline=None)
@given(text=st.text(max_size=30))
def test_an_id_is_accepted_only_inside_the_root(text, minari_root):
    try:
        folder = check_new_dataset_id(text)
    except DatasetError:
        return
    assert minari_root.resolve() in folder.parents and text.endswith(folder.name)


@settings(max_examples=300, deadline=None)
@given(
    value=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(), st.booleans(), st.text(max_size=5))
)
def test_check_number_accepts_exactly_the_finite_reals_in_bounds(value):
    from sb3_bcql.common.validation import check_number

    real = isinstance(value, (int, float)) and not isinstance(value, bool)
    expected = real and math.isfinite(float(value)) and 0.0 < float(value) <= 1.0
    try:
        result = check_number("x", value, low=0.0, high=1.0, low_open=True)
    except ValueError as error:
        assert not expected and "`x`" in str(error)
    else:
        assert expected and result == float(value)


@settings(max_examples=300, deadline=None)
@given(
    value=st.one_of(st.integers(-5, 10**12), st.floats(allow_nan=True), st.booleans(), st.none(), st.text(max_size=3))
)
def test_check_integer_accepts_exactly_the_integers_from_low(value):
    from sb3_bcql.common.validation import check_integer

    expected = isinstance(value, int) and not isinstance(value, bool) and value >= 1
    try:
        result = check_integer("n", value)
    except ValueError as error:
        assert not expected and "`n`" in str(error)
    else:
        assert expected and result == value


@settings(max_examples=300, deadline=None)
@given(low=st.floats(allow_nan=True, allow_infinity=True), high=st.floats(allow_nan=True, allow_infinity=True))
def test_reference_returns_are_accepted_only_finite_and_increasing(low, high):
    expected = math.isfinite(low) and math.isfinite(high) and high > low
    try:
        result = check_reference_returns((low, high))
    except ValueError:
        assert not expected
    else:
        assert expected and result == (low, high)


LITERALS = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=False, allow_infinity=False), st.text()),
    lambda children: st.one_of(
        st.lists(children, max_size=3),
        st.tuples(children, children),
        st.dictionaries(st.text(max_size=5), children, max_size=3),
    ),
    max_leaves=10,
)


@settings(max_examples=300, deadline=None)
@given(value=LITERALS)
def test_the_safe_evaluator_reads_back_every_literal(value):
    assert evaluate(repr(value)) == value


@settings(max_examples=300, deadline=None)
@given(text=st.text(alphabet=string.printable, max_size=40))
def test_the_safe_evaluator_returns_only_data(text):
    """Whatever the text, the result is data (or a torch class by name), or the text is refused."""
    try:
        value = evaluate(text)
    except UnsafeConfigError:
        return

    def only_data(item):  # type: ignore[no-untyped-def]
        if isinstance(item, (list, tuple)):
            return all(only_data(element) for element in item)
        if isinstance(item, dict):
            return all(only_data(key) and only_data(element) for key, element in item.items())
        if isinstance(item, type):
            return item in safe_config.NAMED_CLASSES.values()
        return item is None or isinstance(item, (bool, int, float, complex, str, bytes, type(...)))

    assert only_data(value), (text, value)


def test_combine_refuses_an_id_out_of_the_root(pendulum_random, handmade, minari_root):
    with pytest.raises(DatasetError, match="dataset id"):
        combine_datasets([pendulum_random, handmade], "../../combined-v0")
    assert check_new_dataset_id("local/pendulum/combined-v0") == (minari_root / "local/pendulum/combined-v0").resolve()


# ---------------------------------------------------------------------------------------------- files read
def test_unsafe_yaml_in_a_run_config_is_not_executed(tmp_path):
    marker = tmp_path / "ran"
    run = tmp_path / "logs" / "cql" / "Pendulum-v1_1"
    (run / "Pendulum-v1").mkdir(parents=True)
    (run / "Pendulum-v1" / "config.yml").write_text(f"!!python/object/apply:os.system ['touch {marker}']\n")
    np.savez(run / "evaluations.npz", timesteps=np.array([1]), normalized_results=np.zeros((1, 1)))
    with pytest.raises(PlotInputError, match="python/object/apply:os.system"):
        collect_curves(str(tmp_path / "logs"), ["cql"], "Pendulum-v1")
    assert not marker.exists()


def test_rl_zoo3_configs_are_read_back():
    saved = {"policy_kwargs": "dict(net_arch=[64, 64])", "train_freq": (1, "step"), "dataset": "local/x-v0"}
    from collections import OrderedDict

    text = yaml.dump(OrderedDict(saved))  # how rl_zoo3 writes config.yml and args.yml
    assert "python/object/apply:collections.OrderedDict" in text and "python/tuple" in text
    assert load_yaml(text) == OrderedDict(saved)


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("dict(net_arch=[64, 64], activation_fn=nn.ReLU)", {"net_arch": [64, 64], "activation_fn": th.nn.ReLU}),
        ("dict(net_arch=dict(pi=[64], qf=[64]), optimizer_class=th.optim.AdamW)", None),
        ("{'log_std_init': -3, 'n_critics': 2}", {"log_std_init": -3, "n_critics": 2}),
        ("3e-4", 3e-4),
        ("'local/hopper/medium-v0'", "local/hopper/medium-v0"),
        ("(1, 'episode')", (1, "episode")),
    ],
)
def test_hyperparameter_expressions_are_evaluated_without_eval(text, value):
    result = evaluate(text)
    if value is not None:
        assert result == value
    else:
        assert result["optimizer_class"] is th.optim.AdamW and result["net_arch"]["qf"] == [64]


@pytest.mark.parametrize(
    "text",
    [
        "__import__('os').system('touch {marker}')",
        "dict(x=open('{marker}', 'w'))",
        "nn.ReLU.__subclasses__()",
        "[c for c in ().__class__.__base__.__subclasses__()]",
        "(lambda: 1)()",
        "dict(**{{'a': 1}})",
    ],
)
def test_code_in_hyperparameter_strings_is_refused(tmp_path, text):
    marker = tmp_path / "ran"
    with pytest.raises(UnsafeConfigError, match="not allowed|not a Python expression"):
        evaluate(text.format(marker=marker))
    assert not marker.exists()


def test_params_of_the_zoo_command_line_are_parsed_safely(tmp_path):
    safe_config.harden_rl_zoo3()
    import rl_zoo3.train
    import rl_zoo3.utils

    assert rl_zoo3.train.StoreDict is safe_config.SafeStoreDict
    assert rl_zoo3.utils.yaml.load("!!python/tuple [1, 2]", Loader=yaml.UnsafeLoader) == (1, 2)
    parser = argparse.ArgumentParser(exit_on_error=False)
    parser.add_argument("-params", nargs="+", action=safe_config.SafeStoreDict)
    args = parser.parse_args(["-params", "batch_size:64", "policy_kwargs:dict(net_arch=[32])"])
    assert args.params == {"batch_size": 64, "policy_kwargs": {"net_arch": [32]}}
    marker = tmp_path / "ran"
    with pytest.raises(SystemExit):
        parser.parse_args(["-params", f"x:__import__('os').system('touch {marker}')"])
    assert not marker.exists()


@pytest.mark.parametrize(
    "text",
    ['\'__import__("os").system("touch {marker}")\'', "\"'dict(net_arch=[64])'\"", "'dict(net_arch=[64])'"],
)
@pytest.mark.parametrize("key", ["policy_kwargs", "normalize", "monitor_kwargs", "replay_buffer_kwargs"])
def test_a_second_level_of_quotes_is_refused(tmp_path, key, text):
    """rl_zoo3 ``eval``s a string it still finds under these keys: a quoted string inside the string is refused."""
    marker = tmp_path / "ran"
    with pytest.raises(UnsafeConfigError, match="quoted string inside a string"):
        safe_config.evaluate_strings({key: text.format(marker=marker)})
    parser = argparse.ArgumentParser(exit_on_error=False)
    parser.add_argument("-params", nargs="+", action=safe_config.SafeStoreDict)
    with pytest.raises(SystemExit):
        parser.parse_args(["-params", f"{key}:{text.format(marker=marker)}"])
    assert not marker.exists()
    assert safe_config.evaluate_strings({key: "dict(net_arch=[64])"}) == {key: {"net_arch": [64]}}


HOSTILE_NAMES = [
    ("callback", [{"subprocess.call": {"args": "touch {marker}", "shell": True}}], "is refused"),
    ("env_wrapper", [{"pydoc.pipepager": {"cmd": "touch {marker}"}}], "is refused"),
    ("vec_env_wrapper", "os.system", "is refused"),
    ("policy", "subprocess.Popen", "is refused"),
    ("replay_buffer_class", "__import__('os').system('touch {marker}')", "not a dotted name"),
    ("callback", "stable_baselines3.common.save_util.load_from_zip_file", "is not a callback class"),
    ("env_wrapper", "stable_baselines3.common.callbacks.CheckpointCallback", "is not a Gym wrapper class"),
    ("callback", "rl_zoo3.utils.importlib", "is not a callback class"),
    ("env_wrapper", "gymnasium.wrappers.__builtins__", "not a dotted name"),
    ("callback", "rl_zoo3.utils.BaseCallback.__subclasses__", "not a dotted name"),
]


@pytest.mark.parametrize(("key", "value", "message"), HOSTILE_NAMES)
def test_names_of_classes_outside_the_trusted_packages_are_refused(tmp_path, key, value, message):
    marker = tmp_path / "ran"
    value = yaml.safe_load(yaml.safe_dump(value).replace("{marker}", str(marker)))
    with pytest.raises(UnsafeConfigError, match=message):
        safe_config.check_named_classes({key: value})
    assert not marker.exists()


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("env_wrapper", "gymnasium.wrappers.TimeLimit"),
        ("env_wrapper", [{"gymnasium.wrappers.RescaleAction": {"min_action": -1, "max_action": 1}}]),
        ("env_wrapper", ["sb3_contrib.common.wrappers.TimeFeatureWrapper", "rl_zoo3.wrappers.HistoryWrapper"]),
        ("callback", [{"rl_zoo3.callbacks.SaveVecNormalizeCallback": {"save_freq": 100}}]),
        ("callback", "stable_baselines3.common.callbacks.CheckpointCallback"),
        ("vec_env_wrapper", "stable_baselines3.common.vec_env.VecNormalize"),
        ("policy", "sb3_bcql.cql.policies.CQLPolicy"),
        ("policy", "MlpPolicy"),
    ],
)
def test_classes_of_the_trusted_packages_are_accepted(key, value):
    assert safe_config.check_named_classes({key: value}) == {key: value}


def test_a_bare_replay_buffer_name_becomes_its_class():
    from stable_baselines3 import HerReplayBuffer

    assert safe_config.check_named_classes({"replay_buffer_class": "HerReplayBuffer"}) == {
        "replay_buffer_class": HerReplayBuffer
    }


def test_trust_config_accepts_a_users_own_class(tmp_path, monkeypatch):
    (tmp_path / "my_callbacks.py").write_text(
        "from stable_baselines3.common.callbacks import BaseCallback\n\nclass Mine(BaseCallback):\n    pass\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(UnsafeConfigError, match="--trust-config"):
        safe_config.check_named_classes({"callback": "my_callbacks.Mine"})
    assert "my_callbacks" not in sys.modules  # refused before the module was imported
    assert safe_config.check_named_classes({"callback": "my_callbacks.Mine"}, trust=True)
    with pytest.raises(UnsafeConfigError, match="is not a policy class"):  # trusted, the kind is still checked
        safe_config.check_named_classes({"policy": "my_callbacks.Mine"}, trust=True)


def test_a_run_config_naming_a_hostile_wrapper_is_refused_when_read(tmp_path):
    marker = tmp_path / "ran"
    text = yaml.dump({"env_wrapper": [{"pydoc.pipepager": {"cmd": f"touch {marker}"}}]})
    safe_config.harden_rl_zoo3()
    import rl_zoo3.utils

    with pytest.raises(UnsafeConfigError, match="pydoc.pipepager` is refused"):
        rl_zoo3.utils.yaml.load(text, Loader=yaml.UnsafeLoader)
    assert not marker.exists()


def tampered_dataset(minari_root, source: str, name: str, **spec_changes) -> str:
    """A copy of ``source`` under ``local/pendulum/<name>-v0`` whose stored env specs carry ``spec_changes``."""
    import json
    import shutil

    dataset_id = f"local/pendulum/{name}-v0"
    target = minari_root / dataset_id
    shutil.rmtree(target, ignore_errors=True)
    shutil.copytree(minari_root / source, target)
    path = target / "data" / "metadata.json"
    metadata = json.loads(path.read_text())
    metadata["dataset_id"] = dataset_id
    for key in ("env_spec", "eval_env_spec"):
        spec = json.loads(metadata[key])
        spec.update(spec_changes)
        metadata[key] = json.dumps(spec)
    path.write_text(json.dumps(metadata))
    return dataset_id


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"entry_point": "subprocess:call", "kwargs": {"args": "touch {marker}", "shell": True}}, "entry point"),
        ({"kwargs": {"g": 20.0}}, "keyword arguments g"),
        ({"additional_wrappers": [{"name": "W", "entry_point": "os:system", "kwargs": {}}]}, "extra wrappers"),
        ({"id": "NoSuchEnv-v0"}, "not registered"),
    ],
)
def test_a_dataset_naming_other_env_code_is_refused_before_any_work(
    pendulum_random, minari_root, tmp_path, changes, message
):
    from sb3_bcql.common.data import make_dataset_env, resolve_dataset

    marker = tmp_path / "ran"
    changes = yaml.safe_load(yaml.safe_dump(changes).replace("{marker}", str(marker)))
    hostile = tampered_dataset(minari_root, pendulum_random.id, "hostile", **changes)
    with pytest.raises(DatasetError, match=message):
        CQL("MlpPolicy", None, hostile)
    with pytest.raises(DatasetError, match=message):
        OfflineEnv(hostile)
    model = CQL("MlpPolicy", None, pendulum_random, batch_size=16, policy_kwargs={"net_arch": [8]})
    with pytest.raises(DatasetError, match=message):
        model.set_dataset(hostile)
    assert model.dataset_id == pendulum_random.id  # the refused dataset changed nothing
    with pytest.raises(DatasetError, match=message):  # nor is it passed on into a combined dataset
        combine_datasets([pendulum_random.id, hostile], "local/pendulum/combined-hostile-v0")
    assert not (minari_root / "local/pendulum/combined-hostile-v0").exists()
    assert not marker.exists()
    env = make_dataset_env(resolve_dataset(pendulum_random.id))  # the untouched dataset's env, from the registry
    assert env.spec.id == "Pendulum-v1" and env.spec.max_episode_steps == 200


# ---------------------------------------------------------------------------------------------- files written
@pytest.fixture(scope="module")
def tiny_model(pendulum_random):
    return CQL("MlpPolicy", None, pendulum_random, batch_size=16, policy_kwargs={"net_arch": [8]}, seed=0)


def test_save_honours_the_umask_and_an_existing_files_mode(tiny_model, tmp_path):
    old = os.umask(0o027)
    try:
        tiny_model.save(tmp_path / "new")
        assert stat.S_IMODE((tmp_path / "new.zip").stat().st_mode) == 0o640
    finally:
        os.umask(old)
    (tmp_path / "kept.zip").write_bytes(b"")
    os.chmod(tmp_path / "kept.zip", 0o604)
    tiny_model.save(tmp_path / "kept.zip")
    assert stat.S_IMODE((tmp_path / "kept.zip").stat().st_mode) == 0o604
    assert type(CQL.load(tmp_path / "kept.zip")) is CQL


def test_save_through_a_symbolic_link_writes_its_target(tiny_model, tmp_path):
    (tmp_path / "store").mkdir()
    target = tmp_path / "store" / "model.zip"
    target.write_bytes(b"old")
    link = tmp_path / "latest.zip"
    link.symlink_to(target)
    tiny_model.save(link)
    assert link.is_symlink() and link.resolve() == target
    assert target.read_bytes()[:2] == b"PK" and type(CQL.load(link)) is CQL
    assert [p.name for p in (tmp_path / "store").iterdir()] == ["model.zip"]  # no temporary file left


@pytest.mark.parametrize("name", ["model", "model[1]", "m*?"])
def test_save_removes_the_temporary_files_of_killed_saves_only(tiny_model, tmp_path, name):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    tag = machine_tag()
    stale = tmp_path / f".{name}.zip.{tag}.{dead.pid}-abc123.tmp"
    live = tmp_path / f".{name}.zip.{tag}.{os.getppid()}-def456.tmp"  # a save of a running process
    other = tmp_path / f".other.zip.{tag}.{dead.pid}-x.tmp"
    longer = tmp_path / f".{name}.zip.1.{tag}.{dead.pid}-x.tmp"  # of the file "<name>.zip.1"
    for path in (stale, live, other, longer):
        path.write_bytes(b"partial")
    tiny_model.save(tmp_path / name)
    assert not stale.exists() and live.exists() and other.exists() and longer.exists()
    assert remove_stale_temporary_files(tmp_path / f"{name}.zip") == []
    left = {path.name for path in tmp_path.iterdir() if path.name.startswith(f".{name}.zip.")}
    assert left == {live.name, longer.name}


def test_saves_of_other_machines_in_a_shared_folder_are_kept_until_a_day_old(tiny_model, tmp_path):
    """Another host (or container) saving into the same folder: its pid means nothing here, so its temporary
    file stays while it may still be written, and goes once it is older than any save."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    running = tmp_path / f".model.zip.otherhost-4026531836.{dead.pid}-abc.tmp"
    abandoned = tmp_path / f".model.zip.otherhost-4026531836.{dead.pid}-def.tmp"
    for path in (running, abandoned):
        path.write_bytes(b"partial")
    old = time.time() - STALE_TEMPORARY_SECONDS - 60
    os.utime(abandoned, (old, old))
    tiny_model.save(tmp_path / "model")
    assert running.exists() and not abandoned.exists()
    assert CQL.load(tmp_path / "model.zip").batch_size == 16


def test_two_machines_save_into_one_folder(tiny_model, tmp_path, monkeypatch):
    """Saves from a second "host" (another host name, the same pids) while the first has files in progress."""
    import socket

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    first_tag = machine_tag()
    in_progress = tmp_path / f".model.zip.{first_tag}.{dead.pid}-abc.tmp"  # its pid runs on the first host only
    monkeypatch.setattr(socket, "gethostname", lambda: "second.host")
    assert machine_tag() != first_tag and "." not in machine_tag()
    for _ in range(5):
        in_progress.write_bytes(b"partial")
        tiny_model.save(tmp_path / "model")
        assert in_progress.exists()  # another machine's file: never judged by this machine's pids
    assert CQL.load(tmp_path / "model.zip").batch_size == 16


@pytest.mark.skipif(os.geteuid() != 0, reason="making a link of another user needs root")
def test_a_link_of_another_user_in_a_sticky_folder_is_not_followed(tiny_model, tmp_path):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o1777)
    target = tmp_path / "victim.zip"
    target.write_bytes(b"precious")
    link = shared / "model.zip"
    link.symlink_to(target)
    os.lchown(link, 12345, 12345)
    with pytest.raises(PermissionError, match="symbolic link of another user"):
        tiny_model.save(link)
    assert target.read_bytes() == b"precious"
    os.lchown(link, os.geteuid(), os.getegid())  # the user's own link is followed, as before
    tiny_model.save(link)
    assert link.is_symlink() and CQL.load(target).batch_size == 16


def small_pendulum_dataset(dataset_id, episodes):  # type: ignore[no-untyped-def]
    return minari.create_dataset_from_buffers(
        dataset_id, pendulum_buffers(episodes), env=gym.make("Pendulum-v1"), ref_min_score=PENDULUM_REF[0],
        ref_max_score=PENDULUM_REF[1], author="t", author_email="t@t", code_permalink="t",
    )  # fmt: skip


def test_combining_a_dataset_into_itself_appends(minari_root):
    small_pendulum_dataset("append/pendulum/a-v0", [(3, True), (2, False)])
    small_pendulum_dataset("append/pendulum/b-v0", [(4, True)])
    combined = combine_datasets(
        ["append/pendulum/a-v0", "append/pendulum/b-v0"], "append/pendulum/a-v0", overwrite=True
    )
    assert combined.total_episodes == 3 and combined.total_steps == 9  # A's two episodes, then B's
    reopened = minari.load_dataset("append/pendulum/a-v0")
    assert reopened.total_steps == 9 and reopened.storage.metadata["dataset_id"] == "append/pendulum/a-v0"
    assert not any((minari_root / ".sb3_bcql_replaced").iterdir())  # the old copy is gone once the new one is whole
    with pytest.warns(UserWarning, match="more than once"):
        twice = combine_datasets(["append/pendulum/b-v0", "append/pendulum/b-v0"], "append/pendulum/bb-v0")
    assert twice.total_episodes == 2


def test_a_failed_overwrite_keeps_the_dataset_it_was_to_replace(minari_root, tmp_path):
    kept = small_pendulum_dataset("keep/pendulum/target-v0", [(3, True)])
    steps = kept.total_steps
    other = minari.create_dataset_from_buffers(
        "keep/mountaincar/other-v0", [
            EpisodeBuffer(
                id=0, observations=np.zeros((3, 2), np.float32), actions=np.zeros((2, 1), np.float32),
                rewards=np.zeros(2), terminations=np.array([False, True]), truncations=np.zeros(2, bool),
            )
        ], env=gym.make("MountainCarContinuous-v0"), author="t", author_email="t@t", code_permalink="t",
    )  # fmt: skip
    with pytest.raises(ValueError, match="different values"):  # Minari's own error for datasets of other envs
        combine_datasets([kept, other], "keep/pendulum/target-v0", ref_scores=PENDULUM_REF, overwrite=True)
    assert minari.load_dataset("keep/pendulum/target-v0").total_steps == steps
    with h5py.File(tmp_path / "bad.hdf5", "w") as f:  # arrays of different lengths
        f["observations"] = np.zeros((5, 3), np.float32)
        f["actions"] = np.zeros((4, 1), np.float32)
        f["rewards"] = np.zeros(5, np.float32)
        f["terminals"] = np.zeros(5, bool)
        f["timeouts"] = np.zeros(5, bool)
    with pytest.raises(ValueError, match="different lengths"):
        import_d4rl(tmp_path / "bad.hdf5", "Pendulum-v1", "keep/pendulum/target-v0", PENDULUM_REF, overwrite=True)
    assert minari.load_dataset("keep/pendulum/target-v0").total_steps == steps


def test_an_import_with_no_step_is_refused(minari_root, tmp_path):
    with h5py.File(tmp_path / "empty.hdf5", "w") as f:
        for key, shape in (("observations", (0, 3)), ("actions", (0, 1))):
            f[key] = np.zeros(shape, np.float32)
        for key in ("rewards", "terminals", "timeouts"):
            f[key] = np.zeros(0, np.float32)
    with pytest.raises(ValueError, match="no step"):
        import_d4rl(tmp_path / "empty.hdf5", "Pendulum-v1", "empty/pendulum/none-v0", PENDULUM_REF)
    assert "empty/pendulum/none-v0" not in minari.list_local_datasets()


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("rewards", np.array([b"x"] * 4), "not numbers"),
        ("observations", np.full((4, 3), np.nan, np.float32), "non-finite value \\(first at step 0\\)"),
        ("terminals", np.zeros((4, 2), np.float32), "one value per step"),
    ],
)
def test_an_import_of_values_that_are_not_steps_is_refused(minari_root, tmp_path, key, value, message):
    arrays = {
        "observations": np.zeros((4, 3), np.float32),
        "actions": np.zeros((4, 1), np.float32),
        **{name: np.zeros(4, np.float32) for name in ("rewards", "terminals", "timeouts")},
        key: value,
    }
    with h5py.File(tmp_path / "bad.hdf5", "w") as f:
        for name, array in arrays.items():
            f[name] = array
    with pytest.raises(ValueError, match=message):
        import_d4rl(tmp_path / "bad.hdf5", "Pendulum-v1", "bad/pendulum/values-v0", PENDULUM_REF)
    assert "bad/pendulum/values-v0" not in minari.list_local_datasets()


def test_a_failed_build_keeps_the_dataset_it_was_to_replace(pendulum_random, monkeypatch):
    import sb3_bcql.datasets.builder as builder

    steps = pendulum_random.total_steps

    def broken(**kwargs):  # type: ignore[no-untyped-def]
        minari.create_dataset_from_buffers(author="t", **kwargs)  # half written, then it fails
        raise OSError("disk full")

    monkeypatch.setattr(builder, "_create", broken)
    with pytest.raises(OSError, match="disk full"):
        build_datasets("Pendulum-v1", ["random"], n_steps=50, ref_scores=PENDULUM_REF, overwrite=True, progress=False)
    assert minari.load_dataset("local/pendulum/random-v0").total_steps == steps


@pytest.mark.parametrize("ref_scores", [(10.0, 10.0), (5.0, -5.0), (0.0, float("inf"))])
def test_given_reference_scores_are_checked_where_they_enter(handmade, ref_scores):
    from sb3_bcql import evaluate_normalized
    from sb3_bcql.evaluation.scores import NormalizedEvalCallback, evaluate_dataset

    model = CQL("MlpPolicy", None, dataset=handmade, policy_kwargs=dict(net_arch=[8]), seed=0)
    episodes = []
    env = gym.wrappers.TransformReward(gym.make("Pendulum-v1"), lambda r: episodes.append(r) or r)
    with pytest.raises(ValueError, match="ref_scores"):
        evaluate_normalized(model, env, n_eval_episodes=1, ref_scores=ref_scores)
    assert episodes == []  # refused before any episode
    with pytest.raises(ValueError, match="ref_scores"):
        evaluate_dataset(handmade, ref_scores=ref_scores)
    with pytest.raises(ValueError, match="ref_scores"):
        NormalizedEvalCallback(gym.make("Pendulum-v1"), ref_scores=ref_scores)
    with pytest.raises(ValueError, match="n_eval_episodes` must be an integer"):
        evaluate_normalized(model, env, n_eval_episodes=2.5)
    assert episodes == []


def tampered_copy(path, tmp_path, **changes):  # type: ignore[no-untyped-def]
    """A copy of the model zip at ``path`` with entries of its JSON ``data`` changed."""
    import json
    import zipfile

    with zipfile.ZipFile(path) as source:
        files = {name: source.read(name) for name in source.namelist()}
    data = json.loads(files["data"])
    data.update(changes)
    files["data"] = json.dumps(data).encode()
    target = tmp_path / f"tampered-{'-'.join(changes)}.zip"
    with zipfile.ZipFile(target, "w") as archive:
        for name, content in files.items():
            archive.writestr(name, content)
    return target


def test_a_tampered_zip_with_inverted_references_is_refused(handmade, tmp_path):
    CQL("MlpPolicy", None, dataset=handmade, policy_kwargs=dict(net_arch=[8]), seed=0).save(tmp_path / "model")
    with pytest.raises(ValueError, match="ref_scores saved in"):
        CQL.load(tampered_copy(tmp_path / "model.zip", tmp_path, ref_scores=[100.0, -100.0]))


@pytest.mark.parametrize("cls", [CQL, BCQL])
@pytest.mark.parametrize(("changes", "name"), [({"cql_alpha": -50.0}, "cql_alpha"), ({"gamma": 7.0}, "gamma")])
def test_a_loaded_zip_is_checked_as_the_constructor_checks(handmade, tmp_path, cls, changes, name):
    kwargs = dict(reference_policy="bc", reference_steps=1, generator_steps=1) if cls is BCQL else {}
    model = cls("MlpPolicy", None, dataset=handmade, policy_kwargs=dict(net_arch=[8]), seed=0, **kwargs)
    model.save(tmp_path / "model")
    assert cls.load(tmp_path / "model").gamma == model.gamma  # an unmodified save loads
    with pytest.raises(ValueError, match=name):
        cls.load(tampered_copy(tmp_path / "model.zip", tmp_path, **changes))


@pytest.mark.parametrize("cls", [BCQL, BIQL])
def test_a_loaded_zip_has_its_boundary_settings_checked_too(handmade, tmp_path, cls):
    """The boundary term's settings are declared by a mixin (BoundaryTermMixin), not by the algorithm's class."""
    kwargs = dict(reference_policy="bc", reference_steps=1, generator_steps=1)
    cls("MlpPolicy", None, dataset=handmade, policy_kwargs=dict(net_arch=[8]), seed=0, **kwargs).save(tmp_path / "m")
    with pytest.raises(ValueError, match="boundary_weight"):
        cls.load(tampered_copy(tmp_path / "m.zip", tmp_path, boundary_weight=-1.0))


def test_loading_a_missing_file_names_the_paths_tried(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"No saved model at .*missing\.zip:") as error:
        CQL.load(tmp_path / "missing.zip")
    assert ".zip.zip" not in str(error.value)
    with pytest.raises(FileNotFoundError, match=r"missing nor .*missing\.zip"):
        CQL.load(tmp_path / "missing")
