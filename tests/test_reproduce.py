"""``python -m sb3_bcql.reproduce`` at the tiny scale: every job, the report and its sections, --list/--job/--report,
the models the jobs share, a folder of other settings refused."""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from sb3_bcql.common.data import dataset_fingerprint
from sb3_bcql.reproduce import SCALES, jobs, run_jobs
from sb3_bcql.reproduce.__main__ import main
from sb3_bcql.reproduce.jobs import Job, ResultsFolderError, check_results_folder, prepare, read_record
from sb3_bcql.reproduce.report import datasets_paragraph
from sb3_bcql.reproduce.scales import dataset_id
from sb3_bcql.reproduce.sections import interval_estimates, iqm, paired_verdict

TINY = SCALES["tiny"]


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    main(["--scale", "tiny", "--out", str(out)])
    return out


def test_the_tiny_report_runs_end_to_end_and_holds_every_section(finished):
    report = (finished / "report.md").read_text()
    for section in (
        "## The claims",
        "## Table 1",
        "## Table 2",
        "## Table 3",
        "## Robustness under random perturbations",
        "## Robustness under observation attacks",
        "## The estimator check",
        "## Entropy as a flag of states off the data",
        "## A hole in the data",
    ):
        assert section in report
    assert f"{len(jobs(TINY))} of {len(jobs(TINY))} jobs finished" in report
    # a verdict per claim: Table 1 per estimator, Table 3 and Table 1 the paper's way, Table 2's two, robustness and
    # the attacks per estimator, the estimator check's two, entropy as a flag and the coverage hole per estimator
    assert report.count("- **") == 16
    assert "not judged" not in report
    assert "BCQL (matched) scores above CQL" in report and "per-task best lambda" in report
    assert "Statistical power" in report and "pairs to resolve" in report
    assert "over 2 (task, seed) pairs" in report and "ddof=1" in report  # paired verdicts, the sample std
    assert "| InvertedPendulum-v5-random | 12 |" in report  # the generator's fit along its K = 12 steps
    for plot in ("learning.png", "robustness.png", "attacks.png"):
        assert (finished / plot).stat().st_size > 0 and f"]({plot})" in report
    record = json.loads(jobs(TINY)[1].path(finished).read_text())  # main, BCQL
    assert record["variant"] == "bcql" and np.isfinite(record["score"]) and record["diagnostics"]["kl"] >= 0
    assert record["estimator"] == "sampled" and 0 <= record["mean_abs_action"] <= 1
    assert 0 <= record["diagnostics"]["policy_abs_action_generated"] <= 1
    # the reference (the CQL of the seed, 30 steps) reports its temperature, learned down from 1
    assert 0 < record["diagnostics"]["ref_ent_coef"] < 1
    assert "InvertedPendulum-v5-random: 30 steps, its score is the CQL column's, entropy coefficient" in report
    assert [step for step, _ in record["curve"]] == [15, 30] and record["curve"][-1][1] == record["score"]
    assert json.loads(jobs(TINY)[2].path(finished).read_text())["estimator"] == "matched"
    # every record names the build of the data it trained on; the report lists them, one build, not flagged
    fingerprint = dataset_fingerprint(dataset_id(TINY, "InvertedPendulum-v5", "random"))
    assert record["dataset"] == {"id": "reproduce-tiny/invertedpendulum/random-v0", "fingerprint": fingerprint}
    assert f"InvertedPendulum-v5-random: `{fingerprint}` ({len(jobs(TINY))} records)." in report
    assert "more than one build" not in report
    attacks = _score(finished, "attacks", "cql-bcql")
    assert set(attacks["scores"]) == set(attacks["mean_abs_action"]) == {"cql", "bcql", "bcql-matched"}
    assert set(_score(finished, "robustness", "cql-bcql")["scores"]) == {"cql", "bcql", "bcql-matched"}
    assert set(attacks["mean_abs_action"]["cql"]) == {"data", "random 0.3", "action_diff 0.3", "min_q 0.3"}


def test_a_task_runs_at_its_own_settings(finished):
    from sb3_bcql.bcql import BCQL

    # the tiny scale sets K = 12 for its one task (10 is the scale's): the saved BCQLs were built with it
    for estimator in ("sampled", "matched"):
        path = finished / "models" / "InvertedPendulum-v5-random" / f"bcql-{estimator}-lambda1-betaauto-seed0.zip"
        model = BCQL.load(path)
        assert model.generator_steps == 12 and model.boundary_entropy_estimator == estimator
        assert model.generator.entropy_estimator == "quadrature"  # Eq. 4 climbs the true entropy, whatever Eq. 6's
    assert TINY.for_task("InvertedPendulum-v5", "random").generator_steps == 12 and TINY.generator_steps == 10
    with pytest.raises(ValueError, match="not a task of the tiny scale"):
        dataclasses.replace(TINY, task_settings={"Hopper-v5-medium": {"steps": 5}})
    with pytest.raises(ValueError, match="cannot set \\['seeds'\\]"):
        dataclasses.replace(TINY, task_settings={"InvertedPendulum-v5-random": {"seeds": (3,)}})
    with pytest.raises(ValueError, match="Unknown boundary term 'entropy'"):
        dataclasses.replace(TINY, compared_estimators=("entropy",))
    with pytest.raises(ValueError, match="coverage_cut names"):
        dataclasses.replace(TINY, coverage_cut={"Hopper-v5-medium": (0, 1, "above")})


def _score(results, experiment, variant, seed=0):
    return json.loads(Job(experiment, "InvertedPendulum-v5", "random", variant, seed).path(results).read_text())


def test_the_jobs_share_models_and_give_the_same_results_in_any_order(finished, tmp_path):
    # lambda 0 is the main CQL and lambda 1 the main BCQL: the lambda jobs reused the main jobs' saved models
    assert _score(finished, "lambda", "lambda0")["score"] == _score(finished, "main", "cql")["score"]
    assert _score(finished, "lambda", "lambda1")["score"] == _score(finished, "main", "bcql")["score"]
    # a lambda job run alone, in a fresh folder, trains the models it needs itself and gets the same result
    alone = Job("lambda", "InvertedPendulum-v5", "random", "lambda0.5", 1)
    run_jobs(TINY, tmp_path, [alone])
    assert (tmp_path / "models").is_dir() and not (tmp_path / "main").exists()
    assert json.loads(alone.path(tmp_path).read_text())["score"] == _score(finished, "lambda", "lambda0.5", 1)["score"]
    # and so does an attack job, whose models (CQL, BCQL, the attacker) all come from elsewhere
    shutil.rmtree(tmp_path / "models")
    attack = Job("attacks", "InvertedPendulum-v5", "random", "cql-bcql", 0)
    run_jobs(TINY, tmp_path, [attack])
    assert json.loads(attack.path(tmp_path).read_text())["scores"] == _score(finished, "attacks", "cql-bcql")["scores"]
    # a main BCQL job that finds its model saved (by a lambda job, say) loads it: the same diagnostics
    loaded = tmp_path / "loaded"
    shutil.copytree(finished / "models", loaded / "models")
    for reference in (loaded / "models").rglob("cql-*"):
        reference.unlink()  # a saved BCQL holds its reference: the CQL is neither loaded nor trained again
    bcql = Job("main", "InvertedPendulum-v5", "random", "bcql", 0)
    run_jobs(TINY, loaded, [bcql])
    assert json.loads(bcql.path(loaded).read_text())["diagnostics"] == _score(finished, "main", "bcql")["diagnostics"]
    assert not list((loaded / "models").rglob("cql-*"))


def test_a_results_folder_of_other_settings_is_refused(finished, tmp_path, capsys):
    other = dataclasses.replace(TINY, steps=31)
    before = sorted(path.name for path in finished.iterdir())
    with pytest.raises(ResultsFolderError, match=r"steps differ.*another --out"):
        run_jobs(other, finished)
    assert sorted(path.name for path in finished.iterdir()) == before  # nothing written
    stale = tmp_path / "stale"
    shutil.copytree(finished / "main", stale / "main")
    settings = json.loads((finished / "scale.json").read_text())
    (stale / "scale.json").write_text(json.dumps({**settings, "episodes": 7}))
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:
        main(["--scale", "tiny", "--out", str(stale)])
    assert exit_info.value.code == 2 and re.search(
        r"error: The results folder .*\(episodes differ", capsys.readouterr().err
    )
    # --experiments selects a part of the same settings: the same folder serves
    main(["--scale", "tiny", "--out", str(finished), "--experiments", "lambda", "--list"])
    listed = capsys.readouterr().out.strip().splitlines()
    assert len(listed) == len(TINY.lambdas) * len(TINY.seeds) and all("lambda/" in line for line in listed)


def test_list_job_and_report(finished, capsys):
    main(["--scale", "tiny", "--out", str(finished), "--list"])
    listed = capsys.readouterr().out.strip().splitlines()
    assert len(listed) == len(jobs(TINY)) and all(line.endswith("\tdone") for line in listed)
    target = jobs(TINY)[3]
    before = target.path(finished).read_text()
    target.path(finished).unlink()
    main(["--scale", "tiny", "--out", str(finished), "--report"])
    assert f"missing: {target.name}" in (finished / "report.md").read_text()
    main(["--scale", "tiny", "--out", str(finished), "--job", "3"])
    after = json.loads(target.path(finished).read_text())
    assert {k: v for k, v in after.items() if k not in ("seconds", "finished")} == {
        k: v for k, v in json.loads(before).items() if k not in ("seconds", "finished")
    }  # the job reruns alone and gives the same result
    main(["--scale", "tiny", "--out", str(finished)])  # a rerun skips every finished job
    assert capsys.readouterr().out.count("skip ") == len(jobs(TINY))
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:
        main(["--scale", "tiny", "--out", str(finished), "--job", "999"])
    assert exit_info.value.code == 2 and re.search(r"--job must be in", capsys.readouterr().err)


def test_a_changed_task_is_refused_only_where_the_folder_holds_its_results(finished, tmp_path):
    folder = tmp_path / "folder"
    shutil.copytree(finished, folder)
    task = TINY.task_names[0]
    # a task added to the scale: the folder holds nothing of it, so it serves, and records the new settings
    added = dataclasses.replace(TINY, tasks=(*TINY.tasks, ("InvertedDoublePendulum-v5", "random")))
    check_results_folder(added, folder)
    assert json.loads((folder / "scale.json").read_text())["tasks"][-1] == ["InvertedDoublePendulum-v5", "random"]
    # one task's settings changed while its results are there: refused, naming the task and what to remove
    changed = dataclasses.replace(added, task_settings={task: {**TINY.task_settings.get(task, {}), "steps": 31}})
    with pytest.raises(ResultsFolderError, match=rf"other settings for {task} \(steps differ.*remove .*main/{task}"):
        check_results_folder(changed, folder)
    # the other task is unchanged and has no results; removing the changed task's results lets the folder serve
    for path in [p / name for p in folder.iterdir() for name in (task, f"{task}-hole") if (p / name).is_dir()]:
        shutil.rmtree(path)  # its records, its models, and the models trained on its data's hole
    check_results_folder(changed, folder)
    assert json.loads((folder / "scale.json").read_text())["task_settings"][task]["steps"] == 31
    # results of a task that scale.json does not list are refused: their settings are unknown
    stray = tmp_path / "stray"
    shutil.copytree(finished, stray)
    settings = json.loads((stray / "scale.json").read_text())
    (stray / "scale.json").write_text(json.dumps({**settings, "tasks": []}))
    with pytest.raises(ResultsFolderError, match=rf"holds results of {task} but not the settings"):
        check_results_folder(TINY, stray, record=False)
    # nor does a scale that leaves out a task the folder holds results of (recording it would lose their settings)
    other = dataclasses.replace(
        TINY, tasks=(("InvertedDoublePendulum-v5", "random"),), task_settings={}, coverage_cut={}
    )
    with pytest.raises(ResultsFolderError, match=rf"holds results of {task}, which the tiny scale does not run"):
        check_results_folder(other, finished, record=False)
    (stray / "scale.json").write_text(json.dumps({**settings, "tasks": 3}))
    with pytest.raises(ResultsFolderError, match="holds no settings"):
        check_results_folder(TINY, stray)


def test_records_from_more_than_one_build_of_a_task_s_data_are_flagged():
    def record(task, fingerprint=None):
        env_id, level = task.rsplit("-", 1)
        kept = {"dataset": {"id": "x", "fingerprint": fingerprint}} if fingerprint else {}
        return {"env_id": env_id, "level": level, **kept}

    one = {"a": record("Hopper-v5-medium", "aaaa"), "b": record("Hopper-v5-medium", "aaaa")}
    assert "Hopper-v5-medium: `aaaa` (2 records)." in datasets_paragraph(one)[0]
    assert "more than one build" not in datasets_paragraph(one)[0]
    mixed = {**one, "c": record("Hopper-v5-medium", "bbbb"), "d": record("InvertedPendulum-v5-medium")}
    text = datasets_paragraph(mixed)[0]
    assert "`aaaa` (2 records), `bbbb` (1 record)" in text and "not recorded (1 record)" in text
    assert "**Hopper-v5-medium: records from more than one build" in text
    assert datasets_paragraph({}) == []


def test_the_jobs_of_the_paper_scale():
    paper = jobs(SCALES["paper"])
    assert len({job.env_id + job.level for job in paper}) == 12 and {job.seed for job in paper} == {0, 1, 2, 3}
    assert len(paper) == len({job.name for job in paper})  # one result file per job


def test_the_power_line_counts_the_pairs_a_difference_needs():
    from sb3_bcql.reproduce.sections import pairs_to_resolve

    differences = np.array([-1.6, 1.6] * 10) + 1.0  # spread 1.64 (ddof 1)
    sd = np.std(differences, ddof=1)
    assert pairs_to_resolve(differences) == pytest.approx((2.8016 * sd / 1.6) ** 2, rel=1e-3)
    assert pairs_to_resolve(differences, effect=3.2) == pytest.approx(pairs_to_resolve(differences) / 4)


def test_intervals_and_verdicts():
    scores = np.arange(40, dtype=float).reshape(10, 4)
    assert iqm(scores) == pytest.approx(np.mean(np.sort(scores.ravel())[10:30]))
    estimates = interval_estimates({"a": scores, "b": scores + 100.0})
    point, low, high = estimates["a"]["IQM"]
    assert low <= point <= high and estimates["b"]["mean"][0] == pytest.approx(scores.mean() + 100)
    rng = np.random.default_rng(0)
    assert paired_verdict(1.0 + rng.normal(0, 0.5, 9)) == "holds"
    assert paired_verdict(-1.0 + rng.normal(0, 0.5, 9)) == "does not hold"
    assert paired_verdict(np.array([-1.0, 1.0] * 5)).startswith("not resolved")


def test_a_damaged_record_is_named_reported_missing_and_rerun(finished, tmp_path, capsys):
    folder = tmp_path / "damaged"
    shutil.copytree(finished, folder)
    damaged, moved = jobs(TINY)[0], jobs(TINY)[1]
    damaged.path(folder).write_text('{"job": "trunc')  # a half-written or edited file
    moved.path(folder).write_text(damaged.path(finished).read_text())  # another job's record at this path
    with pytest.warns(UserWarning) as caught:
        main(["--scale", "tiny", "--out", str(folder), "--report"])
    assert any("cannot be read" in str(w.message) and str(damaged.path(folder)) in str(w.message) for w in caught)
    assert any("is not job" in str(w.message) and str(moved.path(folder)) in str(w.message) for w in caught)
    report = (folder / "report.md").read_text()
    assert f"missing: {damaged.name}" in report and moved.name in report.split("missing:")[1]
    capsys.readouterr()
    with pytest.warns(UserWarning):
        main(["--scale", "tiny", "--out", str(folder), "--experiments", damaged.experiment])  # a rerun repairs them
    assert json.loads(damaged.path(folder).read_text())["job"] == damaged.name
    assert json.loads(moved.path(folder).read_text())["job"] == moved.name
    (folder / "scale.json").write_text("{not json")
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:
        main(["--scale", "tiny", "--out", str(folder), "--list"])
    assert exit_info.value.code == 2 and re.search(r"error: .*scale\.json cannot be read", capsys.readouterr().err)


def test_a_job_builds_its_own_task_s_data_only(tmp_path):
    # InvertedDoublePendulum's random data cannot be built without a SAC (no reference returns are known): asked
    # for, it is refused; a job of the other task, and a prepare of that task alone, never ask for it
    two = dataclasses.replace(TINY, tasks=(("InvertedPendulum-v5", "random"), ("InvertedDoublePendulum-v5", "random")))
    two = dataclasses.replace(two, namespace="only-own", task_settings={})
    with pytest.raises(ValueError, match="needs its random and expert returns"):
        prepare(two, [("InvertedDoublePendulum-v5", "random")])
    built = prepare(two, [("InvertedPendulum-v5", "random")])  # its data, and the data with a hole of `coverage`
    assert built == ["only-own/invertedpendulum/random-v0", "only-own/invertedpendulum/random-hole-v0"]
    job = Job("main", "InvertedPendulum-v5", "random", "cql", 0)
    run_jobs(two, tmp_path, [job])
    assert json.loads(job.path(tmp_path).read_text())["dataset"]["id"] == "only-own/invertedpendulum/random-v0"


def test_concurrent_prepares_build_each_dataset_once(tmp_path):
    """Jobs started together on a fresh dataset root: one builds the dataset, the others wait and use it."""
    import os
    import subprocess
    import sys

    code = (
        "import dataclasses, json, sys\n"
        "from sb3_bcql.reproduce import SCALES\n"
        "from sb3_bcql.reproduce.jobs import prepare\n"
        "scale = dataclasses.replace(SCALES['tiny'], tasks=SCALES['tiny'].tasks[:1], namespace='race', "
        "experiments=('main',))\n"
        "print(json.dumps(prepare(scale)))\n"
    )
    env = {**os.environ, "MINARI_DATASETS_PATH": str(tmp_path), "OMP_NUM_THREADS": "1"}
    runs = [
        subprocess.Popen(
            [sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for _ in range(3)
    ]
    outputs = [run.communicate(timeout=300) for run in runs]
    assert all(run.returncode == 0 for run in runs), [err[-2000:] for _, err in outputs]
    built = [json.loads(out.strip().splitlines()[-1]) for out, _ in outputs]
    assert sorted(len(ids) for ids in built) == [0, 0, 1]  # built once
    import minari

    (dataset_id,) = next(ids for ids in built if ids)
    os.environ["MINARI_DATASETS_PATH"], old = str(tmp_path), os.environ["MINARI_DATASETS_PATH"]
    try:
        assert minari.load_dataset(dataset_id).total_steps == TINY.data_steps
    finally:
        os.environ["MINARI_DATASETS_PATH"] = old


def test_table_2_is_judged_on_a_distance_that_survives_a_collapse(tmp_path):
    """A generator whose boundary states move away as beta_G grows while its covariance collapses (the Gaussian KL
    explodes, then falls): the verdict reads the distance, and holds."""
    from sb3_bcql.reproduce.sections import beta_section

    scale = dataclasses.replace(TINY, tasks=TINY.tasks[:1], betas=(0.5, 1.0, 2.0))
    env_id, level = scale.tasks[0]
    kls, distances = {0.5: 0.4, 1.0: 33.0, 2.0: 12.0}, {0.5: 0.2, 1.0: 0.3, 2.0: 0.5}
    records = [
        {
            "env_id": env_id,
            "level": level,
            "beta": beta,
            "diagnostics": {
                "kl": kls[beta] * (1 + 0.1 * seed),
                "mean_distance": distances[beta] + 0.01 * seed,
                "ref_entropy_generated": 1.0,
                "ref_entropy_data": 0.5,
            },
        }
        for beta in scale.betas
        for seed in (0, 1)
    ]
    lines, claims = beta_section(scale, records, tmp_path)
    assert "holds (the mean distance to the data state grows with beta_G on 1 of 1 tasks" in claims[0]
    records[-1]["diagnostics"]["mean_distance"] = records[-2]["diagnostics"]["mean_distance"] = 0.1
    assert "does not hold" in beta_section(scale, records, tmp_path)[1][0]  # the distance shrank at beta_G 2


def test_robustness_is_judged_on_each_models_drop_paired_by_task_and_seed(tmp_path):
    """BCQL scores 10 below CQL everywhere, unperturbed included, and falls exactly as far: comparing scores under
    perturbation says it is less robust; comparing drops says it is not (0 difference), and the verdict is the
    drops'. A BCQL that falls 5 further on every pair is less robust, whatever it starts from."""
    from sb3_bcql.reproduce.sections import attacks_section, robustness_drops

    scale = dataclasses.replace(TINY, compared_estimators=())
    env_id, level = scale.tasks[0]

    def record(seed, extra_drop):
        cql = {"none": 50.0 + seed, "random 0.3": 40.0 + seed, "min_q 0.3": 30.0 + seed}
        bcql = {name: value - 10.0 - (extra_drop if name != "none" else 0.0) for name, value in cql.items()}
        return {"env_id": env_id, "level": level, "seed": seed, "scores": {"cql": cql, "bcql": bcql}}

    drops = robustness_drops(record(0, 0.0)["scores"])
    assert drops == {"cql": -15.0, "bcql": -15.0}
    same = [record(seed, 0.0) for seed in range(4)]
    _, (claim,) = attacks_section(scale, same, tmp_path)
    assert "not resolved" in claim and "+0.0 [+0.0, +0.0] over 4 (task, seed) pairs" in claim
    further = [record(seed, 5.0 + 0.1 * seed) for seed in range(4)]
    _, (claim,) = attacks_section(scale, further, tmp_path)
    assert "does not hold" in claim and "drop - CQL drop: -5.2" in claim


def test_the_new_experiments_records(finished):
    """The estimator check starts from the CQL of its seed; ood's AUROCs are probabilities; the coverage jobs train on
    the data's hole and start inside it."""
    import minari

    from sb3_bcql.reproduce.experiments import auroc

    check = _score(finished, "estimators", "matched")
    assert check["estimator"] == "matched" and check["action_change"] >= 0
    assert check["reference_score"] == _score(finished, "main", "cql")["score"]  # the main CQL, 30 steps
    assert {"policy_entropy_excess_generated", "policy_entropy_gap_generated"} <= set(check["diagnostics"])
    ood = _score(finished, "ood", "cql-bcql")["models"]
    assert set(ood) == {"cql", "bcql", "bcql-matched"}
    assert all(0 <= row[f"auroc {kind}"] <= 1 for row in ood.values() for kind in ("other policy", "noised"))
    cut = _score(finished, "coverage", "bcql-matched", 1)
    starts = [start["value"] for start in cut["starts"].values()]
    assert list(cut["starts"]) == ["0", "10", "25", "50"] and starts[0] == cut["threshold"] and starts == sorted(starts)
    assert cut["shifted"] == pytest.approx(np.mean([start["score"] for start in cut["starts"].values()]))
    assert np.isfinite(cut["nominal"])
    assert (
        finished / "models" / "InvertedPendulum-v5-random-hole" / "bcql-matched-lambda1-betaauto-seed1.zip"
    ).is_file()
    hole = minari.load_dataset(dataset_id(TINY, "InvertedPendulum-v5", "random-hole"))
    states = np.concatenate([episode.observations[:-1, 0] for episode in hole.iterate_episodes()])
    assert states.max() <= cut["threshold"] and 0.7 < len(states) / TINY.data_steps < 0.9  # 80% of the steps kept
    assert auroc(np.array([2.0, 3.0]), np.array([1.0, 0.0])) == 1.0
    assert auroc(np.array([1.0, 0.0]), np.array([1.0, 0.0])) == 0.5


def test_a_saved_generator_fit_gives_what_fitting_again_gives(finished, tmp_path):
    """The BCQLs of a task and seed share one generator fit: a model whose fit was loaded trains to the same weights
    as one that fitted its own."""
    import torch as th

    from sb3_bcql.reproduce.experiments import bcql_model

    saved = finished / "models" / "InvertedPendulum-v5-random" / "generator-betaauto-seed0.pt"
    assert saved.is_file()
    shutil.copytree(finished / "models", tmp_path / "models")
    for path in (tmp_path / "models").rglob("bcql-*"):
        path.unlink()
    loaded, _ = bcql_model(TINY.for_task("InvertedPendulum-v5", "random"), tmp_path, "InvertedPendulum-v5", "random", 0)
    (tmp_path / "models" / "InvertedPendulum-v5-random" / "generator-betaauto-seed0.pt").unlink()
    for path in (tmp_path / "models").rglob("bcql-*"):
        path.unlink()
    fresh, _ = bcql_model(TINY.for_task("InvertedPendulum-v5", "random"), tmp_path, "InvertedPendulum-v5", "random", 0)
    for a, b in zip(loaded.policy.parameters(), fresh.policy.parameters()):
        assert th.equal(a, b)
    assert th.equal(next(loaded.generator.parameters()), next(fresh.generator.parameters()))


def test_a_few_pairs_need_the_t_interval_to_agree():
    """Six pairs whose bootstrap interval clears 0 while the paired t-test's does not (the percentile bootstrap is too
    narrow with few pairs): not resolved. The t interval is the textbook one (t_5 = 2.571)."""
    from sb3_bcql.reproduce.sections import paired_difference_interval, paired_t_interval, t_quantile

    differences = np.array([4.5, 0.2, 3.9, -0.8, 1.8, 3.0])
    assert paired_difference_interval(differences)[1] > 0
    mean, low, high = paired_t_interval(differences)
    half = 2.571 * differences.std(ddof=1) / np.sqrt(6)
    assert (low, high) == pytest.approx((mean - half, mean + half)) and low < 0
    assert paired_verdict(differences).startswith("not resolved")
    assert paired_verdict(differences + 3.0) == "holds"
    assert t_quantile(40) == pytest.approx(2.0211, abs=1e-3) and t_quantile(200) == pytest.approx(1.9719, abs=1e-3)


def test_the_coverage_claim_needs_an_edge_the_hole_explains(tmp_path):
    """A BCQL 2 points above CQL from every start has no edge from the hole (not resolved); one above CQL only from
    the shifted starts has (holds)."""
    from sb3_bcql.reproduce.sections import coverage_section

    scale = dataclasses.replace(TINY, compared_estimators=())
    env_id, level = scale.tasks[0]

    def record(variant, seed, nominal, shifted):
        starts = {"0": {"value": 0.1, "score": shifted}}
        return {"variant": variant, "env_id": env_id, "level": level, "seed": seed, "threshold": 0.05,
                "nominal": nominal, "shifted": shifted, "starts": starts}  # fmt: skip

    def claim(extra_nominal, extra_shifted):
        records = []
        for seed in range(6):
            base = 10.0 + seed
            records.append(record("cql", seed, base, base - 3.0))
            noise = 0.1 * (seed % 3)
            records.append(record("bcql", seed, base + extra_nominal + noise, base - 3.0 + extra_shifted + noise))
        return coverage_section(scale, records, tmp_path)[1][0]

    assert ": not resolved" in claim(2.0, 2.0)  # the same edge from every start
    assert ": holds" in claim(0.0, 2.0)
    assert ": does not hold" in claim(0.0, -2.0)


FAKE_SBATCH = r'''#!/usr/bin/env python3
"""sbatch for the SLURM recipe's test: runs each array's tasks here, in the order submitted, one at a time; a job
whose afterok dependency failed never starts (as SLURM leaves it pending); every call is logged to $FAKE_SLURM."""
import json, os, pathlib, subprocess, sys
state = pathlib.Path(os.environ["FAKE_SLURM"])
data = json.loads(state.read_text()) if state.exists() else {"next": 100, "failed": [], "calls": []}
args, call = sys.argv[1:], {}
for i, arg in enumerate(args):
    if arg.startswith(("--array=", "--dependency=")):
        key, _, value = arg[2:].partition("=")
        call[key] = value
    elif arg == "--wrap":
        call["wrap"] = args[i + 1]
job_id = data["next"]
data["next"] += 1
data["calls"].append({"id": job_id, **call})
first, _, last = call.get("array", "-").partition("-")
if call.get("array") and not int(first) <= int(last):
    sys.exit(f"sbatch: error: Invalid job array specification {call['array']}")
kind, _, after = call.get("dependency", "").partition(":")
if not (kind == "afterok" and any(int(i) in data["failed"] for i in after.split(":"))):
    for task in range(int(first), int(last) + 1) if call.get("array") else [None]:
        env = {**os.environ, **({} if task is None else {"SLURM_ARRAY_TASK_ID": str(task)})}
        with open(state.parent / f"slurm-{job_id}_{task}.out", "w") as out:  # as SLURM, not to sbatch's stdout
            if subprocess.run(["bash", "-c", call["wrap"]], env=env, stdout=out, stderr=out).returncode != 0:
                data["failed"].append(job_id)
state.write_text(json.dumps(data))
print(job_id if "--parsable" in args else f"Submitted batch job {job_id}")
'''


def test_the_slurm_recipe_runs_the_main_array_then_the_rest_then_the_report(tmp_path):
    """The manual's SLURM script (docs/guide/reproduce_slurm.sh), with an sbatch that runs the arrays here."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "sbatch").write_text(FAKE_SBATCH)
    (bin_dir / "sbatch").chmod(0o755)
    script = pathlib.Path(__file__).resolve().parents[1] / "docs" / "guide" / "reproduce_slurm.sh"
    path = f"{bin_dir}:{pathlib.Path(sys.executable).parent}:{os.environ['PATH']}"  # this python first
    env = {**os.environ, "PATH": path, "FAKE_SLURM": str(tmp_path / "slurm.json"),
           "SCALE": "tiny", "OUT": str(tmp_path / "out"), "EXPERIMENTS": "main beta", "SBATCH_FLAGS": "--time=1",
           "OMP_NUM_THREADS": "1"}  # fmt: skip
    result = subprocess.run(["bash", str(script)], env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    calls = json.loads((tmp_path / "slurm.json").read_text())["calls"]
    scale = dataclasses.replace(TINY, experiments=("main", "beta"))
    every = jobs(scale)
    mains = sum(job.experiment == "main" for job in every)
    assert [(c.get("array"), c.get("dependency")) for c in calls] == [
        (f"0-{mains - 1}", None),
        (f"{mains}-{len(every) - 1}", "afterok:100"),
        (None, "afterany:101"),
    ]
    assert all(read_record(job, tmp_path / "out") is not None for job in every)
    assert "## Table 2" in (tmp_path / "out" / "report.md").read_text()
