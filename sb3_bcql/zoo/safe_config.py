"""Reading rl_zoo3's files and strings without running code from them.

rl_zoo3 writes each run's ``config.yml`` and ``args.yml`` with PyYAML's ``dump`` (an ``OrderedDict`` tag,
tuples) and reads them back with the unsafe loader, which builds any Python object a file names: a log folder
from elsewhere could run any command. It also ``eval``\\ s strings: ``policy_kwargs`` (and
``replay_buffer_kwargs``, ``monitor_kwargs``, ``normalize``) of the hyperparameter files, and every
``-params`` / ``--env-kwargs`` value of the command line.

Here:

- :func:`load_yaml` reads YAML with :class:`ZooLoader`, YAML's safe loader plus the two tags rl_zoo3
  writes (``!!python/object/apply:collections.OrderedDict`` and ``!!python/tuple``); any other tag is an
  error, never an object;
- :func:`evaluate` keeps rl_zoo3's convention of Python expressions, evaluated from their syntax tree:
  literals (numbers, strings, ``True``/``False``/``None``, lists, tuples, dicts), ``dict(...)``, ``list(...)``
  and ``tuple(...)`` calls with such arguments, negative numbers, and the classes of ``torch.nn``'s activations
  and ``torch.optim``'s optimisers by name (``nn.ReLU``, ``th.nn.Tanh``, ``th.optim.AdamW``). Anything else
  (another name, an attribute, a call, a lambda, a comprehension) is refused with the text it was in;
  An expression is evaluated once: a value that is still a string after it is refused, as rl_zoo3 would
  ``eval`` that string in turn;
- :func:`check_named_classes` checks the keys that name classes (``policy``, ``replay_buffer_class``,
  ``callback``, ``env_wrapper``, ``vec_env_wrapper``), which rl_zoo3 imports by name: each name must be a class
  of the right kind (a policy, a replay buffer, a callback, a Gym or VecEnv wrapper) defined in one of
  :data:`TRUSTED_PACKAGES`. Any other importable name is taken only with ``--trust-config`` on the command line,
  since importing a module and calling a name can run any code;
- :func:`harden_rl_zoo3` makes ``python -m sb3_bcql.train`` / ``.enjoy`` use all three where rl_zoo3 reads files
  and parses ``-params``.
"""

from __future__ import annotations

import argparse
import ast
import collections
import importlib
import inspect
import re
from typing import Any

import gymnasium as gym
import torch as th
import yaml

#: the keys whose string values rl_zoo3 evaluates as Python, in hyperparameter files and saved configs
#: (and the nested kwargs of BCQL, evaluated the same way here)
EVALUATED_KEYS = (
    "policy_kwargs",
    "replay_buffer_kwargs",
    "monitor_kwargs",
    "normalize",
    "generator_kwargs",
    "reference_kwargs",
)


class UnsafeConfigError(ValueError):
    """A file or string that asks for more than data: an unknown YAML tag, or an expression beyond literals."""


#: the most nodes a YAML document may hold once its aliases are expanded: hyperparameter files and rl_zoo3's
#: configs hold a few hundred; a "billion laughs" document, a few aliases that expand to billions, is refused
#: before anything walks it (printing or copying it would take minutes and gigabytes)
MAX_YAML_NODES = 100_000


def _expanded_nodes(root: yaml.Node, limit: int) -> int:
    """How many nodes ``root`` holds with every alias expanded, counting up to just over ``limit`` (each node
    is visited once: a shared node's size is remembered)."""
    sizes: dict[int, int] = {}
    order: list[yaml.Node] = []
    stack: list[yaml.Node] = [root]
    while stack:  # depth-first, without recursion: children before their parent in ``order``
        node = stack.pop()
        if id(node) in sizes:
            continue
        sizes[id(node)] = 1
        order.append(node)
        if isinstance(node, yaml.SequenceNode):
            stack.extend(node.value)
        elif isinstance(node, yaml.MappingNode):
            stack.extend(item for pair in node.value for item in pair)
    for node in reversed(order):
        if isinstance(node, yaml.SequenceNode):
            children = list(node.value)
        elif isinstance(node, yaml.MappingNode):
            children = [item for pair in node.value for item in pair]
        else:
            continue
        sizes[id(node)] = min(limit + 1, 1 + sum(sizes[id(child)] for child in children))
    return sizes[id(root)]


class BoundedSafeLoader(yaml.SafeLoader):
    """YAML's safe loader, refusing a document of over :data:`MAX_YAML_NODES` nodes once its aliases are
    expanded, or nested too deep to read."""

    def compose_document(self) -> yaml.Node:
        try:
            node = super().compose_document()
        except RecursionError:
            raise UnsafeConfigError("The YAML document is nested too deep to read.") from None
        if node is not None and _expanded_nodes(node, MAX_YAML_NODES) > MAX_YAML_NODES:
            raise UnsafeConfigError(
                f"The YAML document holds over {MAX_YAML_NODES:,} values once its aliases (*name) are expanded: "
                "it is refused as an alias bomb. Write the values out, or share fewer levels of aliases."
            )
        return node


class ZooLoader(BoundedSafeLoader):
    """YAML's safe loader (bounded, :class:`BoundedSafeLoader`), plus the tags of rl_zoo3's ``config.yml`` and
    ``args.yml``."""


def _ordered_dict(loader: ZooLoader, node: yaml.Node) -> collections.OrderedDict:
    """rl_zoo3's dump of an ``OrderedDict``: ``!!python/object/apply:collections.OrderedDict`` over a
    sequence holding one argument, the list of ``[key, value]`` pairs."""
    if not isinstance(node, yaml.SequenceNode):
        raise UnsafeConfigError(f"An OrderedDict at {node.start_mark} not in the form rl_zoo3 writes.")
    arguments = loader.construct_sequence(node, deep=True)
    pairs = arguments[0] if arguments else []
    return collections.OrderedDict((key, value) for key, value in pairs)


def _tuple(loader: ZooLoader, node: yaml.Node) -> tuple:
    return tuple(loader.construct_sequence(node, deep=True))


def _refuse(loader: ZooLoader, suffix: str, node: yaml.Node) -> Any:
    raise UnsafeConfigError(
        f"YAML tag {node.tag!r} at {node.start_mark}: only data is read (and rl_zoo3's OrderedDict and tuple); "
        "a tag that builds a Python object is refused, as it could run code."
    )


ZooLoader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _ordered_dict)
ZooLoader.add_constructor("tag:yaml.org,2002:python/tuple", _tuple)
ZooLoader.add_multi_constructor("tag:yaml.org,2002:python/", _refuse)
ZooLoader.add_multi_constructor("!", _refuse)


def load_yaml(stream: Any, loader: type[yaml.SafeLoader] = ZooLoader) -> Any:
    """Read YAML (a stream or a string) with :class:`ZooLoader` (or another safe ``loader``).

    :raises UnsafeConfigError: the YAML holds a tag that would build another Python object, is an alias bomb
        (:data:`MAX_YAML_NODES`) or is not YAML at all (a binary file, a syntax error), with the reason
    """
    try:
        return yaml.load(stream, Loader=loader)  # noqa: S506 - a SafeLoader
    except yaml.YAMLError as error:
        raise UnsafeConfigError(f"not YAML: {' '.join(str(error).split())}") from None
    except UnicodeDecodeError:
        raise UnsafeConfigError("not YAML: the file is not text (it does not decode as UTF-8).") from None
    except RecursionError:
        raise UnsafeConfigError("The YAML document is nested too deep to read.") from None


def _named_classes() -> dict[str, type]:
    """The classes an expression may name: torch's activations and optimisers, as ``nn.X``, ``th.nn.X``,
    ``th.optim.X`` (and ``torch.`` for ``th.``)."""
    from torch.nn.modules import activation

    names: dict[str, type] = {}
    for name, cls in inspect.getmembers(activation, inspect.isclass):
        if issubclass(cls, th.nn.Module) and cls.__module__ == activation.__name__:
            for prefix in ("nn", "th.nn", "torch.nn"):
                names[f"{prefix}.{name}"] = cls
    for name, cls in inspect.getmembers(th.optim, inspect.isclass):
        if issubclass(cls, th.optim.Optimizer) and cls is not th.optim.Optimizer:
            for prefix in ("th.optim", "torch.optim"):
                names[f"{prefix}.{name}"] = cls
    return names


NAMED_CLASSES = _named_classes()
#: the calls an expression may make, on literal arguments
CALLABLES: dict[str, type] = {"dict": dict, "list": list, "tuple": tuple}


def _dotted(node: ast.AST) -> str | None:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        base = _dotted(node.value)
        return None if base is None else f"{base}.{node.attr}"
    return None


def _value(node: ast.AST, text: str) -> Any:
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        operand = _value(node.operand, text)
        if isinstance(operand, (int, float)) and not isinstance(operand, bool):
            return -operand if isinstance(node.op, ast.USub) else operand
    if isinstance(node, ast.List):
        return [_value(item, text) for item in node.elts]
    if isinstance(node, ast.Tuple):
        return tuple(_value(item, text) for item in node.elts)
    if isinstance(node, ast.Dict) and None not in node.keys:
        keys = [key for key in node.keys if key is not None]
        pairs = [(_value(key, text), _value(value, text)) for key, value in zip(keys, node.values)]
        return _built(dict, [pairs], {}, node, text)
    if isinstance(node, (ast.Name, ast.Attribute)):
        name = _dotted(node)
        if name in NAMED_CLASSES:
            return NAMED_CLASSES[name]
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in CALLABLES:
        if not any(isinstance(arg, ast.Starred) for arg in node.args) and all(k.arg for k in node.keywords):
            args = [_value(arg, text) for arg in node.args]
            kwargs = {k.arg: _value(k.value, text) for k in node.keywords if k.arg is not None}
            return _built(CALLABLES[node.func.id], args, kwargs, node, text)
    segment = ast.get_source_segment(text, node) or ast.dump(node)
    raise UnsafeConfigError(
        f"{segment!r} in {text!r} is not allowed: hyperparameter expressions may hold literals (numbers, strings, "
        "lists, tuples, dicts, True/False/None), dict()/list()/tuple() of them, and torch's activation and "
        "optimiser classes by name (nn.ReLU, th.nn.Tanh, th.optim.AdamW)."
    )


def _built(maker: type, args: list[Any], kwargs: dict[str, Any], node: ast.AST, text: str) -> Any:
    """``maker(*args, **kwargs)`` (``dict``, ``list`` or ``tuple`` of literals), its failure as a refusal."""
    try:
        return maker(*args, **kwargs)
    except (TypeError, ValueError) as error:
        segment = ast.get_source_segment(text, node) or ast.dump(node)
        raise UnsafeConfigError(f"{segment!r} in {text!r} cannot be built: {error}.") from None


#: the longest hyperparameter expression read (a few hundred characters in practice)
MAX_EXPRESSION_LENGTH = 10_000


def evaluate(text: str) -> Any:
    """The value of a hyperparameter expression (see the module's docstring), with no code run.

    :raises UnsafeConfigError: the expression holds more than literals, dict/list/tuple and torch classes, is
        not an expression, cannot be built (``dict(1)``, an unhashable key), or is too long or too deeply nested
    """
    if not isinstance(text, str):
        raise UnsafeConfigError(f"{text!r} is not a string holding a Python expression.")
    if len(text) > MAX_EXPRESSION_LENGTH:
        raise UnsafeConfigError(
            f"An expression of {len(text):,} characters is refused (at most {MAX_EXPRESSION_LENGTH:,})."
        )
    try:
        tree = ast.parse(text.strip(), mode="eval")
        return _value(tree.body, text.strip())
    except SyntaxError as error:
        raise UnsafeConfigError(f"{text!r} is not a Python expression: {error.msg}.") from None
    except (RecursionError, MemoryError):
        raise UnsafeConfigError(f"{text[:60]!r}... is nested too deeply to read.") from None


def evaluate_strings(hyperparams: dict[str, Any], keys: tuple[str, ...] = EVALUATED_KEYS) -> dict[str, Any]:
    """``hyperparams`` with the string values of ``keys`` (those rl_zoo3 would ``eval``) evaluated by
    :func:`evaluate` (in place, and returned)."""
    for key in keys:
        if isinstance(hyperparams.get(key), str):
            hyperparams[key] = evaluate_once(key, hyperparams[key])
    return hyperparams


def evaluate_once(key: str, text: str) -> Any:
    """:func:`evaluate` of the value of ``key``, refused if the result is still a string: rl_zoo3 would
    ``eval`` that string next, so a second level of quotes would get an expression past the evaluator.

    :raises UnsafeConfigError: the expression is refused, or its value is a string
    """
    value = evaluate(text)
    if isinstance(value, str):
        raise UnsafeConfigError(
            f"`{key}: {text!r}` is a quoted string inside a string: its value must be a dict or a literal, such "
            f"as dict(net_arch=[64, 64]), written with one level of quotes (rl_zoo3 would run the inner string as "
            "code)."
        )
    return value


#: the packages whose classes a config may name under :data:`CLASS_KEYS` without ``--trust-config``
TRUSTED_PACKAGES = ("gymnasium", "stable_baselines3", "sb3_contrib", "rl_zoo3", "sb3_bcql")
_DOTTED_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*(\.[A-Za-z][A-Za-z0-9_]*)+\Z")


def _class_kinds() -> dict[str, tuple[type, str]]:
    """What each class-naming key must name: its base class and a word for the error."""
    from stable_baselines3.common.buffers import ReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.policies import BasePolicy
    from stable_baselines3.common.vec_env import VecEnvWrapper

    return {
        "policy": (BasePolicy, "a policy class"),
        "replay_buffer_class": (ReplayBuffer, "a replay buffer class"),
        "callback": (BaseCallback, "a callback class"),
        "env_wrapper": (gym.Wrapper, "a Gym wrapper class"),
        "vec_env_wrapper": (VecEnvWrapper, "a VecEnv wrapper class"),
    }


#: the keys whose values rl_zoo3 imports by name
CLASS_KEYS = ("policy", "replay_buffer_class", "callback", "env_wrapper", "vec_env_wrapper")


def _names_of(key: str, value: Any) -> list[Any]:
    """The names a class key holds: one, a list, or (callbacks and wrappers) ``{name: kwargs}`` items."""
    items = value if isinstance(value, list) else [value]
    names = []
    for item in items:
        if isinstance(item, dict):
            if len(item) != 1:
                raise UnsafeConfigError(f"`{key}`: each item is a name or {{name: kwargs}}, got {item!r}.")
            item = next(iter(item))
        names.append(item)
    return names


def resolve_class_name(key: str, name: Any, trust: bool = False) -> type:
    """The class that ``name`` (a dotted name under ``key``) stands for, imported only once it is allowed.

    Without ``trust``, ``name`` must start with one of :data:`TRUSTED_PACKAGES` and name a class of ``key``'s
    kind defined there; with it, any importable class of that kind.

    :raises UnsafeConfigError: ``name`` is not a dotted name, is outside the trusted packages, or is not such a class
    """
    base, kind = _class_kinds()[key]
    hint = (
        f"names under `{key}` must be {kind} of {', '.join(TRUSTED_PACKAGES)}; to use your own, pass "
        "--trust-config on the command line (importing a module and calling a name can run any code, so do that "
        "only for configs you wrote)"
    )
    if not isinstance(name, str) or not _DOTTED_NAME.match(name):
        raise UnsafeConfigError(f"`{key}: {name!r}` is not a dotted name such as package.module.Class: {hint}.")
    module_name, _, attribute = name.rpartition(".")
    if not trust and module_name.split(".")[0] not in TRUSTED_PACKAGES:
        raise UnsafeConfigError(f"`{key}: {name}` is refused: {hint}.")
    if not trust:
        script = _script_among(module_name)
        if script is not None:
            raise UnsafeConfigError(
                f"`{key}: {name}` is refused: {script} is a script (it runs commands when imported), not a module "
                f"of classes: {hint}."
            )
    try:
        found = getattr(importlib.import_module(module_name), attribute)
    except (ImportError, AttributeError) as error:
        raise UnsafeConfigError(f"`{key}: {name}` cannot be imported ({error}).") from None
    defined_in = getattr(found, "__module__", "") or ""
    if not inspect.isclass(found) or not issubclass(found, base):
        raise UnsafeConfigError(f"`{key}: {name}` is not {kind}: {hint}.")
    if not trust and defined_in.split(".")[0] not in TRUSTED_PACKAGES:
        raise UnsafeConfigError(f"`{key}: {name}` is defined in {defined_in}, outside the trusted packages: {hint}.")
    return found


def _runs_at_import(statement: ast.stmt) -> bool:
    """Whether a module's top-level ``statement`` does more than define: a call, or a loop, on its own line.
    Imports, definitions, assignments, docstrings and ``if``/``try`` blocks of such statements do not."""
    if isinstance(statement, ast.Expr):
        return not isinstance(statement.value, ast.Constant)
    if isinstance(statement, (ast.If, ast.Try)):
        if isinstance(statement, ast.If) and ast.unparse(statement.test).replace("'", '"') == '__name__ == "__main__"':
            return False
        bodies = [statement.body, statement.orelse]
        if isinstance(statement, ast.Try):
            bodies += [handler.body for handler in statement.handlers] + [statement.finalbody]
        return any(_runs_at_import(inner) for body in bodies for inner in body)
    return isinstance(statement, (ast.For, ast.AsyncFor, ast.While, ast.With, ast.AsyncWith))


def _script_among(module_name: str) -> str | None:
    """The first of ``module_name`` and its parent packages that is not imported yet and whose source runs
    commands at import (:func:`_runs_at_import`: ``rl_zoo3.benchmark`` parses the command line and runs a
    benchmark), read without importing it; ``None`` where none does. A module whose source cannot be found or
    read counts as a script."""
    import importlib.util
    import sys

    parts = module_name.split(".")
    for end in range(1, len(parts) + 1):
        name = ".".join(parts[:end])
        if name in sys.modules:
            continue
        try:
            spec = importlib.util.find_spec(name)
        except (ImportError, ValueError):
            return None  # not importable: the import below says so
        if spec is None:
            return None
        origin = spec.origin
        if origin is None or origin == "namespace":  # a namespace package: no code of its own
            continue
        if not origin.endswith(".py"):  # compiled: its source cannot be read
            return name
        try:
            with open(origin, encoding="utf-8") as file:
                tree = ast.parse(file.read(), origin)
        except (OSError, SyntaxError, UnicodeDecodeError, ValueError):
            return name
        if any(_runs_at_import(statement) for statement in tree.body):
            return name
    return None


#: the keys whose values may name a file that building the model unpickles (SB3's zips pickle some of their
#: entries), with the values that name no file
PICKLED_FILE_KEYS: dict[str, tuple[str, ...]] = {"reference_policy": ("bc", "cql")}


def check_unpickled_files(hyperparams: dict[str, Any], trust: bool = False) -> dict[str, Any]:
    """Refuse, unless ``trust``, a value of :data:`PICKLED_FILE_KEYS` that names a file (returned unchanged).

    A model zip is partly pickled: loading one runs any code it names. A config is data, read without running
    code, so a file it names to load is taken only with ``--trust-config``.

    :raises UnsafeConfigError: such a key names a file (or anything but its known values) and ``trust`` is false
    """
    for key, names in PICKLED_FILE_KEYS.items():
        value = hyperparams.get(key)
        if trust or value is None or (isinstance(value, str) and value in names):
            continue
        raise UnsafeConfigError(
            f"`{key}: {value!r}` is refused: a config may set it to {' or '.join(map(repr, names))}. A saved model's "
            "path makes the run load a zip, and loading a zip unpickles it, which can run any code. To reuse a model "
            "you saved yourself, pass --trust-config on the command line, or pass the path in Python "
            f"(BCQL(..., {key}=path))."
        )
    return hyperparams


#: replay buffers rl_zoo3 configs name without a module (rl_zoo3 ``eval``\ s the name in its own namespace)
_BARE_BUFFERS = ("ReplayBuffer", "DictReplayBuffer", "HerReplayBuffer")


def check_named_classes(hyperparams: dict[str, Any], trust: bool = False) -> dict[str, Any]:
    """Check every name under :data:`CLASS_KEYS` with :func:`resolve_class_name` (in place, and returned).

    A ``policy`` without a dot is an alias of the algorithm (``MlpPolicy``) and is left alone. A
    ``replay_buffer_class`` name is replaced by its class, so that rl_zoo3 does not ``eval`` it.

    :raises UnsafeConfigError: a name is refused
    """
    for key in CLASS_KEYS:
        value = hyperparams.get(key)
        if value is None or inspect.isclass(value) or (key == "policy" and isinstance(value, str) and "." not in value):
            continue
        if key == "replay_buffer_class":
            if isinstance(value, str) and value in _BARE_BUFFERS:
                value = f"stable_baselines3.{'her' if value.startswith('Her') else 'common.buffers'}.{value}"
            hyperparams[key] = resolve_class_name(key, value, trust)
            continue
        for name in _names_of(key, value):
            if not inspect.isclass(name):
                resolve_class_name(key, name, trust)
    return hyperparams


class SafeStoreDict(argparse.Action):
    """rl_zoo3's ``StoreDict`` (``-params lr:0.001 policy_kwargs:"dict(net_arch=[64])"``), its values
    evaluated by :func:`evaluate` instead of ``eval``."""

    def __init__(self, option_strings: list[str], dest: str, nargs: Any = None, **kwargs: Any):
        self._nargs = nargs
        super().__init__(option_strings, dest, nargs=nargs, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any, option_string=None):
        parsed = {}
        for argument in values:
            key, _, value = argument.partition(":")
            try:
                parsed[key] = evaluate_once(key, value) if key in EVALUATED_KEYS else evaluate(value)
            except UnsafeConfigError as error:
                parser.error(f"{option_string} {argument}: {error}")
        setattr(namespace, self.dest, parsed)


class _SafeYaml:
    """Stands in for the ``yaml`` module inside rl_zoo3's modules: ``load`` (whatever loader it is asked
    for) reads with :class:`ZooLoader`, evaluates :data:`EVALUATED_KEYS` safely and checks the names of
    :data:`CLASS_KEYS` (any name with ``trust``); the rest is PyYAML's."""

    def __init__(self, trust: bool = False):
        self.trust = trust

    def load(self, stream: Any, Loader: Any = None) -> Any:  # noqa: N803 - PyYAML's signature
        data = load_yaml(stream)
        if isinstance(data, dict):
            evaluate_strings(data)
            check_named_classes(data, self.trust)
        return data

    def __getattr__(self, name: str) -> Any:
        return getattr(yaml, name)


def harden_rl_zoo3(trust: bool = False) -> None:
    """Make rl_zoo3's ``train``/``enjoy`` (as run by ``python -m sb3_bcql.train`` / ``.enjoy``) read YAML with
    :class:`ZooLoader` and parse ``-params`` / ``--env-kwargs`` with :class:`SafeStoreDict` (idempotent).

    rl_zoo3 has no hook for either: its modules' ``yaml`` and ``StoreDict`` names are replaced.

    :param trust: accept any importable class under :data:`CLASS_KEYS` (``--trust-config``)
    """
    import rl_zoo3.enjoy
    import rl_zoo3.train
    import rl_zoo3.utils

    safe_yaml = _SafeYaml(trust)
    for module in (rl_zoo3.utils, rl_zoo3.enjoy):
        module.yaml = safe_yaml  # type: ignore[attr-defined]  # rl_zoo3's module attribute, replaced
    for module in (rl_zoo3.train, rl_zoo3.enjoy, rl_zoo3.utils):
        if hasattr(module, "StoreDict"):
            module.StoreDict = SafeStoreDict  # type: ignore[attr-defined]  # rl_zoo3's module attribute, replaced
