"""The package's structure: no import cycles, and the lower layers import nothing of the upper ones."""

from __future__ import annotations

import ast
import configparser
import pathlib

import sb3_bcql

PACKAGE = pathlib.Path(sb3_bcql.__file__).parent


def module_name(path: pathlib.Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(path): path for path in PACKAGE.rglob("*.py")}


def imported_modules(path: pathlib.Path) -> set[str]:
    """The package's modules that ``path`` imports anywhere (module level, ``TYPE_CHECKING`` blocks and
    functions alike): ``from a.b import c`` names ``a.b.c`` where that is a module, else ``a.b``."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                submodule = f"{node.module}.{alias.name}"
                names.add(submodule if submodule in MODULES else node.module)
    return {name for name in names if name in MODULES}


GRAPH = {name: imported_modules(path) - {name} for name, path in MODULES.items()}


def test_the_graph_is_read():
    assert "sb3_bcql.bcql.boundary" in GRAPH["sb3_bcql.bcql.bcql"]
    assert "sb3_bcql.bcql.reference" in GRAPH["sb3_bcql.bcql.boundary"]
    assert "sb3_bcql.common.finite_checks" in GRAPH["sb3_bcql.common.offline"]


def test_no_import_cycle():
    visiting, done, cycles = [], set(), []

    def visit(name: str) -> None:
        if name in done:
            return
        if name in visiting:
            cycles.append(visiting[visiting.index(name) :] + [name])
            return
        visiting.append(name)
        for other in sorted(GRAPH[name]):
            visit(other)
        visiting.pop()
        done.add(name)

    for name in sorted(GRAPH):
        visit(name)
    assert cycles == [], cycles


def test_lower_layers_import_nothing_above_them():
    # accel (how networks run) and common (the data layer, the offline base) know nothing of the algorithms,
    # nor common of accel;
    # evaluation (scores, perturbations, attacks) stands on common and the registry, which names the algorithms'
    # modules and imports them only when asked (its one import of the base is for the type checker)
    allowed = {
        "sb3_bcql.accel": ("sb3_bcql.accel",),
        "sb3_bcql.common": ("sb3_bcql.common",),
        "sb3_bcql.evaluation": ("sb3_bcql.evaluation", "sb3_bcql.common", "sb3_bcql.registry"),
    }
    assert GRAPH["sb3_bcql.registry"] == {"sb3_bcql.common.offline"}
    for layer, below in allowed.items():
        for name in (n for n in GRAPH if n.startswith(layer)):
            above = [m for m in GRAPH[name] if not m.startswith(below)]
            assert above == [], f"{name} imports {above}"


def test_setup_cfg_installs_every_subpackage_and_the_hyperparameter_files():
    import setuptools

    config = configparser.ConfigParser()
    config.read(PACKAGE.parent / "setup.cfg")
    assert config["options"]["packages"].strip() == "find:"
    found = set(
        setuptools.find_packages(str(PACKAGE.parent), include=config["options.packages.find"]["include"].split())
    )
    assert found == {module_name(path) for path in PACKAGE.rglob("__init__.py")}
    # the hyperparameter files are package data; the top-level folder is a link to them
    assert config["options.package_data"]["sb3_bcql"].strip() == "zoo_hyperparams/*.yml"
    top = PACKAGE.parent / "zoo_hyperparams"
    assert top.is_symlink() and top.resolve() == (PACKAGE / "zoo_hyperparams").resolve()


#: SB3's methods that OfflineAlgorithm copies and adapts (``_setup_learn`` without the env reset,
#: ``_init_callback`` with its own progress bar), by the hash of their source in the SB3 they were copied from
COPIED_FROM_SB3 = {"_setup_learn": "1c5a903f4b48a0fb", "_init_callback": "231048ca40a7c3cf"}


def test_the_copied_sb3_methods_are_those_of_the_installed_sb3():
    """A change in SB3's source of a copied method fails here: review the copy in common/offline.py, then update
    the hash."""
    import hashlib
    import inspect

    import stable_baselines3
    from stable_baselines3.common.base_class import BaseAlgorithm

    for name, expected in COPIED_FROM_SB3.items():
        source = inspect.getsource(getattr(BaseAlgorithm, name))
        found = hashlib.sha256(source.encode()).hexdigest()[:16]
        assert found == expected, f"SB3 {stable_baselines3.__version__} changed BaseAlgorithm.{name}: review the copy"
