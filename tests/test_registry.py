"""The registry, the algorithms' folders, the zoo's files and the docs agree: a new algorithm is its folder, one
registry entry, its hyperparameter file and its docs page, and nothing else names it."""

from __future__ import annotations

import pathlib

import pytest

from sb3_bcql.common.loading import marked_algorithms
from sb3_bcql.common.offline import OfflineAlgorithm
from sb3_bcql.registry import ACTOR_KINDS, ALGORITHMS, algorithm, algorithm_classes
from sb3_bcql.zoo import ZOO_NAMES, load_table, register

REPO = pathlib.Path(__file__).resolve().parents[1]
ENTRIES = pytest.mark.parametrize("entry", ALGORITHMS, ids=[entry.name for entry in ALGORITHMS])


@ENTRIES
def test_each_entry_is_a_folder_with_its_class_and_search_space(entry):
    cls = entry.load()
    assert cls.__name__ == entry.name and issubclass(cls, OfflineAlgorithm)
    folder = REPO / entry.module.replace(".", "/")
    assert {"__init__.py", "search_space.py"} <= {path.name for path in folder.iterdir()}
    assert entry.actor in ACTOR_KINDS
    space = entry.search_space()
    assert {"learning_rate", "batch_size", "net_arch"} <= set(space)
    assert algorithm(entry.name) is entry and algorithm(entry.zoo_name.upper()) is entry


def test_the_zoo_files_are_the_registry():
    files = sorted(path.stem for path in (REPO / "zoo_hyperparams").glob("*.yml"))
    assert files == sorted(entry.zoo_name for entry in ALGORITHMS) == sorted(ZOO_NAMES)
    for entry in ALGORITHMS:
        table = load_table(REPO / "zoo_hyperparams" / f"{entry.zoo_name}.yml")
        if entry.discrete:
            assert {"CartPole-v1", "Acrobot-v1", "LunarLander-v3", "CartPole-v1@random"} <= set(table), entry.name
        else:
            assert {"Pendulum-v1", "Hopper-v5", "InvertedPendulum-v5"} <= set(table), entry.name


def test_the_zoo_registers_every_algorithm():
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS

    register()
    for entry in ALGORITHMS:
        assert ALGOS[entry.zoo_name] is entry.load()
        assert entry.zoo_name in HYPERPARAMS_SAMPLER and entry.zoo_name in HYPERPARAMS_CONVERTER


@ENTRIES
def test_each_algorithm_has_its_docs_page_in_the_site(entry):
    page = REPO / "docs" / "algorithms" / f"{entry.zoo_name}.rst"
    text = page.read_text()
    assert f".. autoclass:: sb3_bcql.{entry.name}" in text or f".. autoclass:: {entry.module}.{entry.name}" in text
    for section in ("Notes", "Can I use it?", "Example", "Results", "Parameters"):
        assert f"\n{section}\n" in text, (entry.name, section)
    index = (REPO / "docs" / "index.rst").read_text()
    assert "algorithms/*" in index  # the site's toctree takes every page of the folder
    pages = sorted(path.stem for path in (REPO / "docs" / "algorithms").glob("*.rst"))
    assert pages == sorted(e.zoo_name for e in ALGORITHMS)


def test_files_are_told_apart_and_the_registry_loads_them_all():
    markers = [cls._file_marker for cls in marked_algorithms(OfflineAlgorithm)]
    assert len(markers) == len(set(markers)), markers
    assert set(algorithm_classes()) <= set(marked_algorithms(OfflineAlgorithm))
    squashed = [algorithm(name).load() for name in ("CQL", "CalQL", "BCQL")]
    assert algorithm_classes(actors=("squashed_gaussian",)) == squashed


def test_an_unknown_name_lists_the_algorithms():
    names = ", ".join(entry.name for entry in ALGORITHMS)
    with pytest.raises(ValueError, match=f"algorithms are {names}"):
        algorithm("sac")
