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
- :func:`harden_rl_zoo3` makes ``python -m sb3_bcql.train`` / ``.enjoy`` use both where rl_zoo3 reads files
  and parses ``-params``.
"""

from __future__ import annotations

import argparse
import ast
import collections
import inspect
from typing import Any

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


class ZooLoader(yaml.SafeLoader):
    """YAML's safe loader, plus the tags of rl_zoo3's ``config.yml`` and ``args.yml``."""


def _ordered_dict(loader: ZooLoader, node: yaml.Node) -> collections.OrderedDict:
    """rl_zoo3's dump of an ``OrderedDict``: ``!!python/object/apply:collections.OrderedDict`` over a
    sequence holding one argument, the list of ``[key, value]`` pairs."""
    if not isinstance(node, yaml.SequenceNode):
        raise UnsafeConfigError(f"An OrderedDict at {node.start_mark} not in the form rl_zoo3 writes.")
    arguments = loader.construct_sequence(node, deep=True)
    pairs = arguments[0] if arguments else []
    return collections.OrderedDict((key, value) for key, value in pairs)


def _tuple(loader: ZooLoader, node: yaml.Node) -> tuple:
    return tuple(loader.construct_sequence(node, deep=True))  # type: ignore[arg-type]


def _refuse(loader: ZooLoader, suffix: str, node: yaml.Node) -> Any:
    raise UnsafeConfigError(
        f"YAML tag {node.tag!r} at {node.start_mark}: only data is read (and rl_zoo3's OrderedDict and tuple); "
        "a tag that builds a Python object is refused, as it could run code."
    )


ZooLoader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _ordered_dict)
ZooLoader.add_constructor("tag:yaml.org,2002:python/tuple", _tuple)
ZooLoader.add_multi_constructor("tag:yaml.org,2002:python/", _refuse)
ZooLoader.add_multi_constructor("!", _refuse)


def load_yaml(stream: Any) -> Any:
    """Read YAML (a stream or a string) with :class:`ZooLoader`.

    :raises UnsafeConfigError: the YAML holds a tag that would build another Python object
    """
    return yaml.load(stream, Loader=ZooLoader)  # noqa: S506 - ZooLoader is a SafeLoader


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
        return {_value(key, text): _value(value, text) for key, value in zip(node.keys, node.values)}  # type: ignore[arg-type]
    if isinstance(node, (ast.Name, ast.Attribute)):
        name = _dotted(node)
        if name in NAMED_CLASSES:
            return NAMED_CLASSES[name]
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in CALLABLES:
        if not any(isinstance(arg, ast.Starred) for arg in node.args) and all(k.arg for k in node.keywords):
            args = [_value(arg, text) for arg in node.args]
            kwargs = {k.arg: _value(k.value, text) for k in node.keywords}
            return CALLABLES[node.func.id](*args, **kwargs)
    segment = ast.get_source_segment(text, node) or ast.dump(node)
    raise UnsafeConfigError(
        f"{segment!r} in {text!r} is not allowed: hyperparameter expressions may hold literals (numbers, strings, "
        "lists, tuples, dicts, True/False/None), dict()/list()/tuple() of them, and torch's activation and "
        "optimiser classes by name (nn.ReLU, th.nn.Tanh, th.optim.AdamW)."
    )


def evaluate(text: str) -> Any:
    """The value of a hyperparameter expression (see the module's docstring), with no code run.

    :raises UnsafeConfigError: the expression holds more than literals, dict/list/tuple and torch classes
    """
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as error:
        raise UnsafeConfigError(f"{text!r} is not a Python expression: {error.msg}.") from None
    return _value(tree.body, text.strip())


def evaluate_strings(hyperparams: dict[str, Any], keys: tuple[str, ...] = EVALUATED_KEYS) -> dict[str, Any]:
    """``hyperparams`` with the string values of ``keys`` (those rl_zoo3 would ``eval``) evaluated by
    :func:`evaluate` (in place, and returned)."""
    for key in keys:
        if isinstance(hyperparams.get(key), str):
            hyperparams[key] = evaluate(hyperparams[key])
    return hyperparams


class SafeStoreDict(argparse.Action):
    """rl_zoo3's ``StoreDict`` (``-params lr:0.001 policy_kwargs:"dict(net_arch=[64])"``), its values
    evaluated by :func:`evaluate` instead of ``eval``."""

    def __init__(self, option_strings: list[str], dest: str, nargs: Any = None, **kwargs: Any):
        self._nargs = nargs
        super().__init__(option_strings, dest, nargs=nargs, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any, option_string=None):  # type: ignore[no-untyped-def]
        parsed = {}
        for argument in values:
            key, _, value = argument.partition(":")
            try:
                parsed[key] = evaluate(value)
            except UnsafeConfigError as error:
                parser.error(f"{option_string} {argument}: {error}")
        setattr(namespace, self.dest, parsed)


class _SafeYaml:
    """Stands in for the ``yaml`` module inside rl_zoo3's modules: ``load`` (whatever loader it is asked
    for) reads with :class:`ZooLoader` and evaluates :data:`EVALUATED_KEYS` safely; the rest is PyYAML's."""

    def load(self, stream: Any, Loader: Any = None) -> Any:  # noqa: N803 - PyYAML's signature
        data = load_yaml(stream)
        if isinstance(data, dict):
            evaluate_strings(data)
        return data

    def __getattr__(self, name: str) -> Any:
        return getattr(yaml, name)


def harden_rl_zoo3() -> None:
    """Make rl_zoo3's ``train``/``enjoy`` (as run by ``python -m sb3_bcql.train`` / ``.enjoy``) read YAML with
    :class:`ZooLoader` and parse ``-params`` / ``--env-kwargs`` with :class:`SafeStoreDict` (idempotent).

    rl_zoo3 has no hook for either: its modules' ``yaml`` and ``StoreDict`` names are replaced.
    """
    import rl_zoo3.enjoy
    import rl_zoo3.train
    import rl_zoo3.utils

    safe_yaml = _SafeYaml()
    for module in (rl_zoo3.utils, rl_zoo3.enjoy):
        module.yaml = safe_yaml  # type: ignore[attr-defined]
    for module in (rl_zoo3.train, rl_zoo3.enjoy, rl_zoo3.utils):
        if hasattr(module, "StoreDict"):
            module.StoreDict = SafeStoreDict  # type: ignore[attr-defined]
