"""rl-zoo integration: the real rl_zoo3 CLI in subprocesses, on the suite's small Pendulum dataset."""

from __future__ import annotations

import inspect
import os
import pathlib
import pickle
import re
import subprocess
import sys

import gymnasium as gym
import numpy as np
import optuna
import pytest
import yaml
from conftest import PENDULUM_REF

from sb3_bcql import BCQL, CQL
from sb3_bcql.common.data import normalized_score
from sb3_bcql.zoo import ZooConfigError, load_table, select_entry
from sb3_bcql.zoo.plots import collect_curves, plot_curves

REPO = pathlib.Path(__file__).resolve().parents[1]
CONF = {algo: str(REPO / "zoo_hyperparams" / f"{algo}.yml") for algo in ("cql", "bcql")}
PAPER_TASKS = [
    (env, level)
    for env in ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5")
    for level in ("medium", "medium-replay", "medium-expert", "expert")
]
TINY = ["--num-threads", "1", "--eval-episodes", "1", "--verbose", "0"]


def run_cli(module: str, *args: str, cwd: pathlib.Path, check: bool = True) -> subprocess.CompletedProcess:
    """``python -m <module> args`` in ``cwd``, with the suite's MINARI_DATASETS_PATH."""
    result = subprocess.run(
        [sys.executable, "-m", module, *args],
        cwd=cwd,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    if check and result.returncode != 0:
        raise AssertionError(f"{module} {' '.join(args)} failed:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}")
    return result


# ---------------------------------------------------------------- the hyperparameter files
def test_entry_selection():
    table = {
        "Hopper-v5": {"dataset": "mujoco/hopper/medium-v0", "cql_alpha": 10.0},
        "Hopper-v5@medium-replay": {"dataset": "local/hopper/medium-replay-v0", "cql_alpha": 5.0},
        "Walker2d-v5@expert": {"dataset": "mujoco/walker2d/expert-v0"},
    }
    assert select_entry(table, "Hopper-v5") == ("Hopper-v5", table["Hopper-v5"])
    assert select_entry(table, "Hopper-v5", "medium-replay")[1]["cql_alpha"] == 5.0
    key, entry = select_entry(table, "Hopper-v5", "local/hopper/medium-replay-v0")  # the entry made for that id
    assert key == "Hopper-v5@medium-replay" and entry["cql_alpha"] == 5.0
    key, entry = select_entry(table, "Hopper-v5", "local/hopper/other-v0")  # the default entry, dataset replaced
    assert key == "Hopper-v5" and entry == {"dataset": "local/hopper/other-v0", "cql_alpha": 10.0}
    assert table["Hopper-v5"]["dataset"] == "mujoco/hopper/medium-v0"  # the table is not modified
    with pytest.raises(ZooConfigError, match="Entries for Hopper-v5: \\(default\\), medium-replay"):
        select_entry(table, "Hopper-v5", "expert")
    with pytest.raises(ZooConfigError, match="no entry for Ant-v5"):
        select_entry(table, "Ant-v5")
    with pytest.raises(ZooConfigError, match="no entry 'Walker2d-v5'"):
        select_entry(table, "Walker2d-v5")
    with pytest.raises(ZooConfigError, match="no default entry 'Walker2d-v5' to reuse"):
        select_entry(table, "Walker2d-v5", "local/walker2d/other-v0")


@pytest.mark.parametrize("algo", ["cql", "bcql"])
def test_zoo_hyperparams_files(algo):
    """Every entry names a registered env, a dataset id of that env, and only arguments the algorithm takes."""
    table = load_table(CONF[algo])
    model_class = {"cql": CQL, "bcql": BCQL}[algo]
    accepted = set(inspect.signature(model_class.__init__).parameters) | set(inspect.signature(CQL.__init__).parameters)
    zoo_only = {"n_timesteps", "policy"}
    for key, entry in table.items():
        env_id, _, task = key.partition("@")
        gym.spec(env_id)  # raises if the env id is not registered
        short = env_id.split("-v")[0].lower()
        assert re.fullmatch(rf"(mujoco|local)/{short}/[a-z-]+-v\d+", entry["dataset"]), (key, entry["dataset"])
        if task:
            assert entry["dataset"].split("/")[-1].startswith(task + "-v"), key
        assert set(entry) - zoo_only <= accepted, (key, set(entry) - zoo_only - accepted)
        assert int(entry["n_timesteps"]) > 0
    for env_id, level in PAPER_TASKS:
        key = env_id if level == "medium" else f"{env_id}@{level}"
        entry = table[key]
        public = level in ("medium", "expert")
        assert entry["dataset"].startswith("mujoco/" if public else "local/"), key
        assert int(entry["n_timesteps"]) == 1_000_000
        if algo == "bcql":  # the paper's settings
            assert entry["boundary_weight"] == 1.0 and entry["generator_steps"] == 5000
            assert entry["generator_kwargs"]["entropy_weight"] > 0
    for small in ("Pendulum-v1", "InvertedPendulum-v5"):
        assert int(table[small]["n_timesteps"]) <= 10_000


# ---------------------------------------------------------------- train, enjoy, continue, plot
@pytest.fixture(scope="module")
def trained_run(pendulum_random, tmp_path_factory):
    """``train --algo cql`` on Pendulum random data: 200 steps, evaluations (2 episodes) and checkpoints every 100."""
    cwd = tmp_path_factory.mktemp("zoo")
    run_cli(
        "sb3_bcql.train",
        *("--algo", "cql", "--env", "Pendulum-v1", "--dataset", "random", "-conf", CONF["cql"]),
        *("-n", "200", "--eval-freq", "100", "--save-freq", "100", "--seed", "3", "-tb", "tb", "-P"),
        *("-params", "cql_alpha:2.5", "batch_size:64", *TINY),
        *("--eval-episodes", "2"),  # rl_zoo3's all_plots fails on a single run of single-episode evaluations
        cwd=cwd,
    )
    return cwd, cwd / "logs" / "cql" / "Pendulum-v1_1"


def test_train_writes_the_zoo_layout(trained_run):
    _, run = trained_run
    model = CQL.load(run / "Pendulum-v1.zip")
    assert model.num_timesteps == 200 and model._n_updates == 200
    assert model.cql_alpha == 2.5 and model.batch_size == 64  # -params reached the model
    assert model.replay_buffer is None  # loaded without the dataset: no buffer
    assert (run / "rl_model_100_steps.zip").is_file() and (run / "best_model.zip").is_file()
    config = yaml.load((run / "Pendulum-v1" / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert dict(config)["dataset"] == "local/pendulum/random-v0" and dict(config)["cql_alpha"] == 2.5
    with np.load(run / "evaluations.npz") as log:
        assert list(log["timesteps"]) == [100, 200]
        np.testing.assert_allclose(log["normalized_results"], normalized_score(log["results"], PENDULUM_REF))
    assert list((trained_run[0] / "tb" / "Pendulum-v1").glob("CQL_1/events.out.tfevents.*"))


def test_enjoy_runs_the_trained_model(trained_run):
    cwd, _ = trained_run
    result = run_cli(
        "sb3_bcql.enjoy",
        *("--algo", "cql", "--env", "Pendulum-v1", "-f", "logs", "--exp-id", "1", "--no-render", "-n", "400"),
        cwd=cwd,
    )
    assert "Loading logs/cql/Pendulum-v1_1/Pendulum-v1.zip" in result.stdout
    assert re.search(r"2 Episodes\nMean reward: -\d", result.stdout), result.stdout[-500:]


def test_continue_training_with_i(trained_run):
    cwd, run = trained_run
    run_cli(
        "sb3_bcql.train",
        *("--algo", "cql", "--env", "Pendulum-v1", "--dataset", "random", "-conf", CONF["cql"]),
        *("-n", "50", "--eval-freq", "-1", "-i", str(run / "Pendulum-v1.zip"), *TINY),
        cwd=cwd,
    )
    before = CQL.load(run / "Pendulum-v1.zip")
    after = CQL.load(cwd / "logs" / "cql" / "Pendulum-v1_2" / "Pendulum-v1.zip")
    assert after._n_updates == before._n_updates + 50  # the loaded model went on: 200 + 50 updates
    assert not np.allclose(
        before.policy.actor.mu.weight.detach().numpy(), after.policy.actor.mu.weight.detach().numpy()
    )


def test_learning_curves(trained_run, tmp_path):
    cwd, _ = trained_run
    (curve,) = collect_curves(str(cwd / "logs"), ["cql", "bcql"], "Pendulum-v1")  # the -i run has no evaluations
    assert curve.dataset == "local/pendulum/random-v0" and list(curve.timesteps) == [100, 200]
    with np.load(cwd / "logs" / "cql" / "Pendulum-v1_1" / "evaluations.npz") as log:
        np.testing.assert_allclose(curve.scores[0], log["normalized_results"].mean(axis=1))
    plot_curves([curve], tmp_path / "curve.png")
    assert (tmp_path / "curve.png").stat().st_size > 1000
    # rl_zoo3's own all_plots reads the normalised scores too
    out = tmp_path / "all_plots"
    run_cli(
        "rl_zoo3.cli",
        *("all_plots", "-a", "cql", "-e", "Pendulum-v1", "-f", "logs", "-k", "normalized_results"),
        *("--no-display", "--no-million", "-o", str(out)),
        cwd=cwd,
    )
    with open(f"{out}.pkl", "rb") as file:
        processed = pickle.load(file)
    np.testing.assert_allclose(processed["Pendulum-v1"]["CQL-logs"]["mean"], curve.scores.mean(axis=0))


# ---------------------------------------------------------------- -optimize without an env: the FQE objective
def test_optimize_with_the_ope_objective_needs_no_env_episodes(pendulum_random, tmp_path):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    run_cli(
        "sb3_bcql.train",
        *("--algo", "cql", "--env", "Pendulum-v1", "--dataset", "random", "-conf", CONF["cql"]),
        *("-n", "40", "-optimize", "--n-trials", "2", "--n-evaluations", "2", "--storage", storage),
        *("--study-name", "ope", "--sampler", "random", "--pruner", "none", "--no-optim-plots", "--seed", "0"),
        *("--objective", "ope", "--ope-steps", "30"),
        *("-params", "batch_size:64", "policy_kwargs:dict(net_arch=[32])"),
        *TINY,
        cwd=tmp_path,
    )
    trials = optuna.load_study(study_name="ope", storage=storage).trials
    assert [t.state for t in trials] == [optuna.trial.TrialState.COMPLETE] * 2
    for trial in trials:  # FQE's value (Pendulum's rewards are negative), not a score of env episodes
        assert trial.value < 0 and "mean_return" not in trial.user_attrs
        assert trial.user_attrs["fqe_initial_value_std"] > 0
        assert sorted(trial.intermediate_values) == [1, 2]  # one report per evaluation
    result = run_cli("sb3_bcql.train", "--algo", "cql", "--env", "Pendulum-v1", "--objective", "x", cwd=tmp_path,
                     check=False)  # fmt: skip
    assert result.returncode != 0 and "invalid choice: 'x'" in result.stderr


# ---------------------------------------------------------------- -optimize with a storage
def test_optimize_with_storage_then_train_from_a_trial(pendulum_random, tmp_path):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    common = ("--algo", "bcql", "--env", "Pendulum-v1", "--dataset", "random", "-conf", CONF["bcql"])
    tiny_bcql = (
        "-params",
        "reference_steps:30",
        "generator_steps:10",
        "batch_size:64",
        "policy_kwargs:dict(net_arch=[32])",
    )
    run_cli(
        "sb3_bcql.train",
        *common,
        *("-n", "60", "-optimize", "--n-trials", "2", "--n-evaluations", "1", "--storage", storage),
        *("--study-name", "s", "--sampler", "random", "--pruner", "none", "--no-optim-plots", "--seed", "0"),
        *tiny_bcql,
        *TINY,
        cwd=tmp_path,
    )
    study = optuna.load_study(study_name="s", storage=storage)
    trials = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(trials) == 2
    for trial in trials:  # the objective is the normalised score of the evaluation's mean return
        assert trial.value == pytest.approx(float(normalized_score(trial.user_attrs["mean_return"], PENDULUM_REF)))
        # searched: all but what -params fixed (batch_size, policy_kwargs → net_arch)
        assert set(trial.params) == {
            "learning_rate",
            "actor_learning_rate",
            "cql_alpha",
            "boundary_weight",
            "entropy_weight",
        }
    assert list((tmp_path / "logs" / "bcql").glob("report_Pendulum-v1_2-trials-60-random-none_*.csv"))

    # a trial's hyperparameters reach a training run (--storage/--study-name/--trial-id; trial 0, which rl_zoo3 skips)
    run_cli(
        "sb3_bcql.train",
        *common,
        *("-n", "20", "--eval-freq", "-1", "--storage", storage, "--study-name", "s", "--trial-id", "0"),
        *tiny_bcql,
        *TINY,
        cwd=tmp_path,
    )
    model = BCQL.load(tmp_path / "logs" / "bcql" / "Pendulum-v1_2" / "Pendulum-v1.zip")  # _1: the -optimize run
    params = study.trials[0].params
    assert model.boundary_weight == pytest.approx(params["boundary_weight"])
    assert model.generator_kwargs["entropy_weight"] == pytest.approx(params["entropy_weight"])
    assert model.cql_alpha == pytest.approx(params["cql_alpha"])
    assert model.batch_size == 64 and model.policy_kwargs["net_arch"] == [32]


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "env_id, dataset, message",
    [
        ("Pendulum-v1", "local/pendulum/nothing-v0", "python -m sb3_bcql.datasets build"),
        ("Pendulum-v1", "expert", "no entry 'Pendulum-v1@expert'"),
        ("InvertedPendulum-v5", "local/pendulum/random-v0", "observation space"),
    ],
)
def test_bad_dataset_fails_before_any_folder(pendulum_random, tmp_path, env_id, dataset, message):
    result = run_cli(
        "sb3_bcql.train",
        *("--algo", "cql", "--env", env_id, "--dataset", dataset, "-conf", CONF["cql"], *TINY),
        cwd=tmp_path,
        check=False,
    )
    assert result.returncode != 0
    assert message in result.stderr and "Traceback" not in result.stderr, result.stderr[-2000:]
    assert not (tmp_path / "logs").exists()


HOSTILE_ENTRIES = {
    "callback": [{"subprocess.call": {"args": "touch {marker}", "shell": True}}],
    "env_wrapper": [{"pydoc.pipepager": {"text": "x", "cmd": "touch {marker}"}}],
    "policy_kwargs": '\'__import__("os").system("touch {marker}")\'',
}


@pytest.mark.parametrize("key", HOSTILE_ENTRIES)
def test_a_hostile_hyperparameter_file_runs_nothing(pendulum_random, tmp_path, key):
    """Code smuggled into a ``-conf`` file: an error before any folder, and the marker file is never made."""
    marker = tmp_path / "ran"
    entry = {"dataset": "local/pendulum/random-v0", "n_timesteps": 10, key: HOSTILE_ENTRIES[key]}
    conf = tmp_path / "hostile.yml"
    conf.write_text(yaml.safe_dump({"Pendulum-v1": entry}).replace("{marker}", str(marker)))
    result = run_cli(
        "sb3_bcql.train",
        *("--algo", "cql", "--env", "Pendulum-v1", "-conf", str(conf), *TINY),
        cwd=tmp_path,
        check=False,
    )
    assert result.returncode != 0 and "Traceback" not in result.stderr, result.stderr[-2000:]
    assert "error:" in result.stderr and ("refused" in result.stderr or "quoted string" in result.stderr)
    assert not marker.exists() and not (tmp_path / "logs").exists()


def test_enjoy_refuses_a_run_config_naming_a_hostile_wrapper(trained_run, tmp_path):
    """A downloaded run whose ``config.yml`` names a shell command as its wrapper: refused before the model loads;
    the same run with its own config still plays."""
    import shutil

    cwd, run = trained_run
    copy = tmp_path / "logs" / "cql" / "Pendulum-v1_1"
    shutil.copytree(run, copy)
    marker = tmp_path / "ran"
    config = copy / "Pendulum-v1" / "config.yml"
    saved = yaml.load(config.read_text(), Loader=yaml.UnsafeLoader)
    saved["env_wrapper"] = [{"pydoc.pipepager": {"text": "x", "cmd": f"touch {marker}"}}]
    config.write_text(yaml.dump(saved))
    args = ("--algo", "cql", "--env", "Pendulum-v1", "-f", "logs", "--exp-id", "1", "--no-render", "-n", "10")
    result = run_cli("sb3_bcql.enjoy", *args, cwd=tmp_path, check=False)
    assert result.returncode != 0 and "Traceback" not in result.stderr, result.stderr[-2000:]
    assert "pydoc.pipepager` is refused" in result.stderr and "--trust-config" in result.stderr
    assert "Mean reward" not in result.stdout and not marker.exists()  # stopped before the model played


ON_PENDULUM = ("--algo", "cql", "--env", "Pendulum-v1", "--dataset", "random", "-conf", CONF["cql"], *TINY)


@pytest.mark.parametrize(
    ("module", "args", "message"),
    [
        ("sb3_bcql.train", ("--algo", "cql", "--env", "NoSuch-v0"), "NoSuch-v0 not found in gym registry"),
        ("sb3_bcql.train", (*ON_PENDULUM, "-params", "cql_alpha:-1"), "`cql_alpha` must be a finite number >= 0"),
        ("sb3_bcql.train", (*ON_PENDULUM, "-params", "policy_kwargs:dict(net_arch=[-3])"), "`net_arch` must be"),
        ("sb3_bcql.train", (*ON_PENDULUM, "-params", "nosuch:3"), "`nosuch` is not a hyperparameter of CQL"),
        ("sb3_bcql.enjoy", ("--algo", "cql", "--env", "Pendulum-v1", "-f", "nologs"), "folder was not found"),
        ("sb3_bcql.datasets", ("build", "--env", "NoSuch-v0", "--levels", "random"), "NoSuch"),
        ("sb3_bcql.reproduce", ("--scale", "tiny", "--out", "afile/sub"), "cannot be made or written"),
        ("sb3_bcql.plot", ("-f", "nologs", "-e", "Pendulum-v1"), "no evaluations.npz"),
    ],
)
def test_every_command_line_says_what_is_wrong_without_a_traceback(pendulum_random, tmp_path, module, args, message):
    (tmp_path / "afile").write_text("")
    result = run_cli(module, *args, cwd=tmp_path, check=False)
    assert result.returncode != 0 and "Traceback" not in result.stderr, result.stderr[-2000:]
    assert message in result.stderr, result.stderr[-2000:]
    assert not (tmp_path / "logs").exists()  # refused before rl_zoo3 made a run folder
