"""Hostile and careless input, where it enters: configs that would unpickle or run code, data that would train
silently wrong, files that would hang a command or lose data, and the error each gets instead.

Each test rebuilds one case (a zip with a ``__reduce__`` payload, a YAML alias bomb, a dataset with a flag inside
an episode, ...) and checks the refusal: what it says, that nothing ran and that nothing was made or lost.
"""

from __future__ import annotations

import base64
import json
import os
import pathlib
import pickle
import signal
import subprocess
import sys
import warnings
import zipfile
import zlib

import gymnasium as gym
import h5py
import minari
import numpy as np
import pytest
import torch as th
import yaml
from conftest import pendulum_buffers
from gymnasium import spaces
from minari.data_collector import EpisodeBuffer
from test_zoo import CONF, TINY, run_cli

from sb3_bcql import CQL, FQE
from sb3_bcql.common.data import (
    MAX_EPISODE_STEPS,
    REPLACED_DATASETS,
    DatasetError,
    dataset_env_spec,
    dataset_root,
    load_transitions,
    replacing_dataset,
    resolve_dataset,
)
from sb3_bcql.evaluation.ope import selection
from sb3_bcql.reproduce.jobs import Job, read_record
from sb3_bcql.zoo import ZooConfigError, load_table
from sb3_bcql.zoo.plots import PlotInputError, collect_curves
from sb3_bcql.zoo.safe_config import (
    MAX_YAML_NODES,
    UnsafeConfigError,
    check_unpickled_files,
    evaluate,
    load_yaml,
    resolve_class_name,
)

SMALL = dict(batch_size=16, policy_kwargs=dict(net_arch=[8]), seed=0)


def payload_zip(path: pathlib.Path, marker: pathlib.Path) -> pathlib.Path:
    """A file that looks like an SB3 model zip, whose ``data`` entry unpickles into ``open(marker, "w")``."""

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    serialized = base64.b64encode(pickle.dumps(Payload())).decode()
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("data", json.dumps({"policy_class": {":type:": "<class 'type'>", ":serialized:": serialized}}))
    return path


# ------------------------------------------------------------------------------------ nothing unpickles from a config
@pytest.mark.parametrize("route", ["conf", "params"])
def test_a_config_naming_a_model_file_loads_nothing(pendulum_random, tmp_path, route):
    """``reference_policy: ref.zip`` in a hyperparameter file or in ``-params``: refused before any folder, and the
    zip's payload never runs (SB3's load would unpickle it)."""
    marker = tmp_path / "ran"
    reference = payload_zip(tmp_path / "ref.zip", marker)
    args = ["--algo", "bcql", "--env", "Pendulum-v1", *TINY]
    if route == "conf":
        entry = {"dataset": "local/pendulum/random-v0", "n_timesteps": 10, "reference_policy": str(reference)}
        (tmp_path / "conf.yml").write_text(yaml.safe_dump({"Pendulum-v1": entry}))
        args += ["-conf", str(tmp_path / "conf.yml")]
    else:
        args += ["--dataset", "random", "-conf", CONF["bcql"], "-params", f"reference_policy:'{reference}'"]
    result = run_cli("sb3_bcql.train", *args, cwd=tmp_path, check=False)
    assert result.returncode != 0 and "Traceback" not in result.stderr, result.stderr[-2000:]
    assert "`reference_policy:" in result.stderr and "--trust-config" in result.stderr
    assert not marker.exists() and not (tmp_path / "logs").exists()


def test_trust_config_lets_a_config_name_a_model_file():
    assert check_unpickled_files({"reference_policy": "cql"}) == {"reference_policy": "cql"}
    assert check_unpickled_files({"reference_policy": "ref.zip"}, trust=True)["reference_policy"] == "ref.zip"
    for value in ("ref.zip", ["cql"], 3):
        with pytest.raises(UnsafeConfigError, match="reference_policy"):
            check_unpickled_files({"reference_policy": value})


def test_a_trusted_package_module_that_is_a_script_is_not_imported():
    """``rl_zoo3.benchmark`` parses the command line and runs a benchmark when imported: a config naming a class
    there is refused from its source, and the module is never imported."""
    with pytest.raises(UnsafeConfigError, match="rl_zoo3.benchmark is a script"):
        resolve_class_name("callback", "rl_zoo3.benchmark.Anything")
    assert "rl_zoo3.benchmark" not in sys.modules
    assert resolve_class_name("callback", "rl_zoo3.callbacks.SaveVecNormalizeCallback").__name__ == (
        "SaveVecNormalizeCallback"
    )


# --------------------------------------------------------------------------------- configs read within bounds
def billion_laughs(levels: int = 6) -> str:
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{k}: &a{k} [{', '.join([f'*a{k - 1}'] * 10)}]" for k in range(1, levels)]
    return "\n".join(lines) + "\n"


def test_a_yaml_alias_bomb_is_refused_before_it_is_expanded(tmp_path):
    with pytest.raises(UnsafeConfigError, match="alias bomb"):
        load_yaml(billion_laughs())
    conf = tmp_path / "bomb.yml"
    conf.write_text("Pendulum-v1:\n  dataset: local/pendulum/random-v0\n  n_timesteps: 10\n" + billion_laughs())
    with pytest.raises(ZooConfigError, match="alias bomb"):
        load_table(conf)
    # shared anchors of a normal size stay readable: the templates of the shipped files use them
    assert load_yaml("a: &t {x: 1}\nb:\n  <<: *t\n  y: 2\n")["b"] == {"x": 1, "y": 2}
    assert MAX_YAML_NODES >= 10_000


@pytest.mark.parametrize(
    "content",
    [billion_laughs(), "\x89PNG\r\n\x1a\n\x00\x00\xff\xfe", "a: [unclosed\n"],
    ids=["bomb", "binary", "syntax"],
)
def test_train_on_a_conf_that_is_no_hyperparameter_file_says_so(pendulum_random, tmp_path, content):
    conf = tmp_path / "conf.yml"
    conf.write_bytes(content.encode("latin-1"))
    args = ("--algo", "cql", "--env", "Pendulum-v1", "-conf", str(conf), *TINY)
    result = run_cli("sb3_bcql.train", *args, cwd=tmp_path, check=False)
    assert result.returncode != 0 and "Traceback" not in result.stderr, result.stderr[-2000:]
    assert "error:" in result.stderr and "cannot be read as a hyperparameter file" in result.stderr
    assert not (tmp_path / "logs").exists()


@pytest.mark.parametrize(
    "text",
    ["-" * 5000 + "1", "dict(1)", "{[1]: 2}", "tuple(1, 2)", "[" * 3000 + "]" * 3000, "1" * 20_000, "dict(**{1: 2})"],
    ids=["unary", "dict-of-int", "unhashable-key", "tuple-of-two", "deep", "long", "starred"],
)
def test_the_safe_evaluator_turns_every_failure_into_its_refusal(text):
    with pytest.raises(UnsafeConfigError):
        evaluate(text)


# ------------------------------------------------------------------ every write atomic, every replace recoverable
def test_sigterm_during_an_overwrite_restores_the_old_dataset(minari_root, tmp_path):
    """A replacement killed with SIGTERM (``timeout``, ``kill``, a batch scheduler's limit) once the old dataset
    is moved aside: the old one is back in its place, whole."""
    from test_reliability import small_pendulum_dataset

    small_pendulum_dataset("sigterm/pendulum/old-v0", [(3, True), (2, False)])
    script = (
        "import signal, sys\n"
        "from sb3_bcql.common.data import replacing_dataset\n"
        "with replacing_dataset('sigterm/pendulum/old-v0', overwrite=True) as aside:\n"
        "    print(aside, flush=True)\n"
        "    signal.pause()\n"
    )
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, env=dict(os.environ))
    aside = pathlib.Path(child.stdout.readline().strip())  # the old dataset is aside now
    assert aside.is_dir() and not (minari_root / "sigterm/pendulum/old-v0").exists()
    child.send_signal(signal.SIGTERM)
    assert child.wait(timeout=60) == 128 + signal.SIGTERM
    assert not aside.exists()
    assert minari.load_dataset("sigterm/pendulum/old-v0").total_steps == 5


def test_a_dataset_left_aside_by_a_killed_replacement_is_named(minari_root):
    """After a ``SIGKILL`` nothing can restore the old dataset: the next read of the id, and the next
    replacement, say where it lies and how to restore it, instead of using a half-written one."""
    from test_reliability import small_pendulum_dataset

    small_pendulum_dataset("orphan/pendulum/data-v0", [(3, True)])
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    from sb3_bcql.common.data import _host

    orphan = dataset_root() / REPLACED_DATASETS / f"orphan__pendulum__data-v0.{_host()}.{dead.pid}.1"
    orphan.mkdir(parents=True)
    try:
        with pytest.raises(DatasetError, match=f"lies at {orphan}"):
            resolve_dataset("orphan/pendulum/data-v0")
        with pytest.raises(DatasetError, match="move"):
            with replacing_dataset("orphan/pendulum/data-v0", overwrite=True):
                raise AssertionError("the replacement must not start")
        assert (minari_root / "orphan/pendulum/data-v0").is_dir()  # nothing was moved
    finally:
        orphan.rmdir()
    assert resolve_dataset("orphan/pendulum/data-v0").total_steps == 3


# --------------------------------------------------------------------------- datasets checked where they are opened
def custom_dataset(dataset_id, episodes, **spaces_and_env):
    return minari.create_dataset_from_buffers(
        dataset_id, episodes, author="t", author_email="t@t", code_permalink="t", **spaces_and_env
    )


def test_a_dataset_whose_spaces_are_not_its_envs_is_refused_without_env(minari_root):
    """An action space of [-100, 100] recorded over Pendulum ([-2, 2]): with ``env=None`` the policy would learn
    actions of +-98 that the env clips. And observations of another shape than the recorded env's."""
    wide = spaces.Box(-100.0, 100.0, (1,), np.float32)
    custom_dataset(
        "spaces/pendulum/wide-v0",
        pendulum_buffers([(4, True)]),
        env="Pendulum-v1",
        action_space=wide,
        observation_space=gym.make("Pendulum-v1").observation_space,
    )
    with pytest.raises(DatasetError, match="the env it records, 'Pendulum-v1'.*bounds"):
        CQL("MlpPolicy", None, dataset="spaces/pendulum/wide-v0", **SMALL)
    episode = EpisodeBuffer(
        id=0,
        observations=np.zeros((4, 5), np.float32),
        actions=np.zeros((3, 1), np.float32),
        rewards=np.zeros(3),
        terminations=np.array([False, False, True]),
        truncations=np.zeros(3, bool),
    )
    custom_dataset(
        "spaces/pendulum/shape-v0",
        [episode],
        env="Pendulum-v1",
        observation_space=spaces.Box(-1.0, 1.0, (5,), np.float32),
        action_space=gym.make("Pendulum-v1").action_space,
    )
    with pytest.raises(DatasetError, match="observation space.*shape"):
        CQL("MlpPolicy", None, dataset="spaces/pendulum/shape-v0", **SMALL)


@pytest.mark.parametrize(
    ("field", "flags", "message"),
    [
        ("terminations", [0.0, 0.0, 0.5], "holds 0.5 at step 2"),
        ("terminations", [0.0, np.nan, 1.0], "holds nan at step 1"),
        ("terminations", [False, True, False], "is set at step 1 of 3"),
        ("truncations", [True, False, True], "is set at step 0 of 3"),
    ],
    ids=["half", "nan", "termination-inside", "truncation-inside"],
)
def test_flags_that_are_not_episode_ends_are_refused(minari_root, field, flags, message):
    episode = pendulum_buffers([(3, False)])[0]
    other = "truncations" if field == "terminations" else "terminations"
    episode = EpisodeBuffer(
        id=0,
        observations=episode.observations,
        actions=episode.actions,
        rewards=episode.rewards,
        **{field: np.asarray(flags), other: np.zeros(3, bool)},
    )
    dataset_id = f"flags/pendulum/{field}-{zlib.crc32(repr(flags).encode())}-v0"
    custom_dataset(dataset_id, [episode], env=gym.make("Pendulum-v1"))
    with pytest.raises(DatasetError, match=f"`{field}` of episode 0 .*{message}"):
        load_transitions(resolve_dataset(dataset_id))


def test_observations_far_outside_the_space_are_named_in_a_warning(minari_root):
    episodes = pendulum_buffers([(3, True), (2, False)])
    episodes[1].observations[1, 2] = 8000.0  # Pendulum's angular velocity is within [-8, 8]
    custom_dataset("bounds/pendulum/far-v0", episodes, env=gym.make("Pendulum-v1"))
    with pytest.warns(UserWarning, match=r"lie outside its observation space \(the farthest 500 times.*dimension 2"):
        load_transitions(resolve_dataset("bounds/pendulum/far-v0"))
    inside = EpisodeBuffer(
        id=0,
        observations=np.zeros((3, 3), np.float32),
        actions=np.zeros((2, 1), np.float32),
        rewards=np.zeros(2),
        terminations=np.array([0, 1], bool),
        truncations=np.zeros(2, bool),
    )
    custom_dataset("bounds/pendulum/inside-v0", [inside], env=gym.make("Pendulum-v1"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_transitions(resolve_dataset("bounds/pendulum/inside-v0"))


def edit_metadata(dataset_id: str, edit) -> pathlib.Path:
    path = dataset_root() / dataset_id / "data" / "metadata.json"
    metadata = json.loads(path.read_text())
    edit(metadata)
    path.write_text(json.dumps(metadata))
    return path


@pytest.mark.parametrize("limit", [10**30, True, -5, 2.5])
def test_a_recorded_episode_limit_must_be_a_sane_count(minari_root, limit):
    from test_reliability import small_pendulum_dataset

    dataset_id = f"limits/pendulum/limit{zlib.crc32(repr(limit).encode())}-v0"
    small_pendulum_dataset(dataset_id, [(3, True)])

    def set_limit(metadata):
        spec = json.loads(metadata["env_spec"])
        spec["max_episode_steps"] = limit
        metadata["env_spec"] = json.dumps(spec)

    edit_metadata(dataset_id, set_limit)
    with pytest.raises(DatasetError, match=f"`max_episode_steps` = {limit!r}.*from 1 to {MAX_EPISODE_STEPS:,}"):
        dataset_env_spec(resolve_dataset(dataset_id))


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("total_steps", 10**13, "says 10000000000000, but its episodes record 3 steps"),
        ("total_episodes", 10**13, "says 10000000000000, but its storage holds 1 episodes"),
        ("total_steps", -1, "not a count"),
        ("total_episodes", "1", "not a count"),
    ],
)
def test_metadata_counts_that_disagree_with_the_storage_are_named(minari_root, field, value, message):
    """``total_steps`` 10**13 made the loader try to allocate 72.8 TiB; Minari itself allocates an index per
    recorded episode. Both are refused, naming the field, before any allocation."""
    from test_reliability import small_pendulum_dataset

    dataset_id = f"counts/pendulum/{field.replace('_', '-')}-{zlib.crc32(repr(value).encode())}-v0"
    small_pendulum_dataset(dataset_id, [(3, True)])
    edit_metadata(dataset_id, lambda metadata: metadata.update({field: value}))
    with pytest.raises(DatasetError, match=f"`{field}` .*{message}"):
        resolve_dataset(dataset_id)
    with h5py.File(dataset_root() / dataset_id / "data" / "main_data.hdf5") as file:
        assert "episode_0" in file  # the data was only read


def test_a_metadata_space_of_another_shape_than_the_arrays_is_named(minari_root):
    from test_reliability import small_pendulum_dataset

    small_pendulum_dataset("counts/pendulum/shape-v0", [(3, True)])
    box = {"type": "Box", "dtype": "float32", "shape": [4], "low": [-1.0] * 4, "high": [1.0] * 4}
    edit_metadata("counts/pendulum/shape-v0", lambda metadata: metadata.update(observation_space=json.dumps(box)))
    with pytest.raises(DatasetError, match=r"`observations` of episode 0 .*shape \(3,\) each.*shape \(4,\)"):
        load_transitions(resolve_dataset("counts/pendulum/shape-v0"))


# ------------------------------------------------------------------------ settings that failed only partway
@pytest.mark.parametrize(
    ("policy_kwargs", "message"),
    [
        (dict(activation_fn=th.nn.MultiheadAttention), "built without arguments.*MultiheadAttention"),
        (dict(optimizer_class=th.optim.LBFGS), "LBFGS.*cannot take a plain step"),
        (dict(optimizer_kwargs=dict(betas=1)), "Adam.*cannot take a plain step"),
        (dict(activation_fn=th.nn.Softmax2d), "Softmax2d fails so"),
    ],
)
def test_policy_kwargs_that_would_fail_in_training_are_refused_at_construction(policy_kwargs, message):
    with pytest.raises(ValueError, match=message):
        CQL.check_settings("MlpPolicy", policy_kwargs=policy_kwargs)
    CQL.check_settings("MlpPolicy", policy_kwargs=dict(activation_fn=th.nn.Tanh, optimizer_class=th.optim.AdamW))


def test_a_reward_scale_that_overflows_the_critics_is_refused(handmade):
    """``reward_scale=1e38`` took every reward to inf in the float32 critics: refused at construction; a scale in
    bounds that still takes this data's rewards beyond them is refused when the buffer is filled, naming both."""
    model = CQL("MlpPolicy", None, dataset=handmade, **SMALL)
    with pytest.raises(ValueError, match="`reward_scale` must be a finite number >= -1e\\+06 and <= 1e\\+06"):
        FQE(model, handmade, reward_scale=1e38)
    with pytest.raises(ValueError, match="`reward_scale` 1e\\+06 and `reward_bias` 1e\\+10 .* beyond 1e\\+10"):
        CQL("MlpPolicy", None, dataset=handmade, reward_scale=1e6, reward_bias=1e10, **SMALL)


def test_select_policy_checks_every_candidate_before_fitting_any(handmade, inverted_pendulum_random, monkeypatch):
    fitted = []
    monkeypatch.setattr(FQE, "learn", lambda self, *args, **kwargs: fitted.append(self))
    good = CQL("MlpPolicy", None, dataset=handmade, **SMALL)
    other_task = CQL("MlpPolicy", None, dataset=inverted_pendulum_random, **SMALL)
    with pytest.raises(DatasetError, match="Candidate 'other'.*Nothing was fitted"):
        selection.select_policy({"good": good, "other": other_task}, handmade, n_steps=10)
    assert fitted == []


def test_an_ope_callback_on_another_tasks_dataset_stops_before_any_step(handmade, inverted_pendulum_random):
    model = CQL("MlpPolicy", None, dataset=handmade, **SMALL)
    callback = selection.OPECallback(eval_freq=5, n_steps=5, dataset=inverted_pendulum_random)
    with pytest.raises(DatasetError, match="OPECallback's dataset .*observation space"):
        model.learn(10, callback=callback)
    assert model.num_timesteps == 0


ON_PENDULUM = ("--algo", "cql", "--env", "Pendulum-v1", "--dataset", "random", "-conf", CONF["cql"], *TINY)


@pytest.mark.parametrize(
    ("module", "args", "message"),
    [
        ("sb3_bcql.train", (*ON_PENDULUM, "-params", "n_timesteps:-5"), "`n_timesteps` must be an integer >= 1"),
        ("sb3_bcql.train", (*ON_PENDULUM, "-params", "policy_kwargs:[1]"), "`policy_kwargs` must be a dict"),
        ("sb3_bcql.train", (*ON_PENDULUM, "-params", "policy_kwargs:{1: 2}"), "`policy_kwargs` keys are the"),
        ("sb3_bcql.train", (*ON_PENDULUM, "-params", "learning_rate:1e999"), "`learning_rate` must be a finite"),
        ("sb3_bcql.train", (*ON_PENDULUM, "-params", f"learning_rate:{10**400}"), "`learning_rate` is 100000000000"),
        ("sb3_bcql.train", (*ON_PENDULUM, "-params", "policy_kwargs:dict(optimizer_class=th.optim.LBFGS)"), "LBFGS"),
        ("sb3_bcql.train", (*ON_PENDULUM, "-i", "afile.zip"), "-i afile.zip is not a zip file"),
        ("sb3_bcql.train", (*ON_PENDULUM, "--env-kwargs", "nonsense:1"), "cannot be made with the env kwargs"),
        ("sb3_bcql.enjoy", ("--algo", "cql", "--env", "Pendulum-v1", "--env-kwargs", "nonsense:1"), "nonsense"),
        ("sb3_bcql.plot", ("-f", ".", "-e", "Pendulum-v1", "-o", "curves.nosuch"), "the image format must be"),
        ("sb3_bcql.plot", ("-f", ".", "-e", "Pendulum-v1", "-o", "nofolder/c.png"), "does not exist"),
    ],
)
def test_command_lines_refuse_bad_settings_before_any_work(pendulum_random, tmp_path, module, args, message):
    (tmp_path / "afile.zip").write_text("not a zip")
    result = run_cli(module, *args, cwd=tmp_path, check=False)
    assert result.returncode != 0 and "Traceback" not in result.stderr, result.stderr[-2000:]
    assert message in result.stderr, result.stderr[-2000:]
    assert not (tmp_path / "logs").exists()


# ------------------------------------------------------------------------------------ records and plots checked
def write_evaluations(folder: pathlib.Path, run: str, timesteps, results) -> None:
    path = folder / "cql" / f"Pendulum-v1_{run}"
    path.mkdir(parents=True)
    np.savez(path / "evaluations.npz", timesteps=np.asarray(timesteps), normalized_results=np.asarray(results))


def test_plot_refuses_runs_evaluated_at_different_timesteps(tmp_path):
    write_evaluations(tmp_path, "1", [100, 200, 300], [[1.0], [2.0], [3.0]])
    write_evaluations(tmp_path, "2", [150, 300, 450], [[1.0], [2.0], [3.0]])
    with pytest.raises(PlotInputError, match="Pendulum-v1_2 was evaluated at timesteps \\[150, 300, 450\\]"):
        collect_curves(str(tmp_path), ["cql"], "Pendulum-v1")


@pytest.mark.parametrize(
    ("timesteps", "results", "message"),
    [
        ([100, 200], [[1.0], [np.nan]], "NaN or inf"),
        ([100, 200], [1.0, 2.0], "got shapes"),
        ([200, 100], [[1.0], [2.0]], "do not increase"),
        (None, None, "cannot be read as rl_zoo3's evaluations.npz"),
        ("no-key", None, "has no 'normalized_results'"),
        ("config", None, "config.yml cannot be read"),
    ],
    ids=["nan", "one-dimensional", "decreasing", "not-npz", "missing-key", "hostile-config"],
)
def test_plot_names_a_file_it_cannot_use(tmp_path, timesteps, results, message):
    run = tmp_path / "cql" / "Pendulum-v1_1"
    if timesteps is None:
        run.mkdir(parents=True)
        (run / "evaluations.npz").write_text("not an npz")
    elif timesteps == "no-key":
        run.mkdir(parents=True)
        np.savez(run / "evaluations.npz", timesteps=np.array([100]), results=np.array([[1.0]]))
    elif timesteps == "config":
        write_evaluations(tmp_path, "1", [100], [[1.0]])
        (run / "Pendulum-v1").mkdir()
        (run / "Pendulum-v1" / "config.yml").write_text("!!python/object/apply:os.system ['touch ran']\n")
    else:
        write_evaluations(tmp_path, "1", timesteps, results)
    result = run_cli("sb3_bcql.plot", "-f", str(tmp_path), "-e", "Pendulum-v1", cwd=tmp_path, check=False)
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr[-2000:]
    assert message in result.stderr and result.stderr.count("error:") == 1, result.stderr[-2000:]
    assert not (tmp_path / "ran").exists()


JOB = Job("main", "Pendulum-v1", "random", "cql", 0)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        ({"env_id": "Hopper-v5"}, "says env_id 'Hopper-v5'"),
        ({"seed": "0"}, "says seed '0'"),
        ({"score": float("nan")}, "holds nan at score"),
        ({"curve": [1.0, 1e308]}, "holds 1e\\+308 at curve > 1"),
    ],
)
def test_a_record_that_disagrees_with_its_path_or_holds_no_number_is_malformed(tmp_path, edit, message):
    record = {"job": JOB.name, "experiment": "main", "env_id": "Pendulum-v1", "level": "random", "variant": "cql",
              "seed": 0, "score": 50.0, "curve": [1.0, 2.0]}  # fmt: skip
    path = JOB.path(tmp_path)
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(record))
    assert read_record(JOB, tmp_path) == record
    path.write_text(json.dumps({**record, **edit}))
    with pytest.warns(UserWarning, match=message):
        assert read_record(JOB, tmp_path) is None
