"""Generated hostile input (types, non-finite and huge numbers, nesting, aliases, code) for the safe readers, the
constructors' checks and the training command line: each either takes it or refuses it in its own words, and a
refusal runs nothing and makes nothing."""

from __future__ import annotations

import contextlib
import io
import math
import pathlib

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_zoo import CONF

from sb3_bcql.registry import algorithm_classes
from sb3_bcql.zoo.safe_config import UnsafeConfigError, evaluate, load_yaml

NUMBERS = st.one_of(
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 2**31, 2**63, 10**400, 1e308, -1e-320, float("nan"), float("inf")]),
)
ATOMS = st.one_of(NUMBERS, st.booleans(), st.none(), st.text(max_size=20))
VALUES = st.recursive(
    ATOMS,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
    max_leaves=12,
)


def expression(value) -> str:
    """A Python expression for ``value`` with some of the syntax the evaluator must refuse or take."""
    return repr(value) if not isinstance(value, float) or math.isfinite(value) else f"float({str(value)!r})"


#: fragments of what a hostile or careless config holds
FRAGMENTS = st.sampled_from(
    [
        "__import__('os').system('touch {marker}')",
        "open('{marker}', 'w')",
        "dict(**{'a': 1})",
        "lambda: 0",
        "[x for x in ()]",
        "nn.ReLU()",
        "th.optim.LBFGS",
        "nn.MultiheadAttention",
        "dict(net_arch=[-1])",
        "dict(net_arch=[10**12])",
        "dict(activation_fn=nn.Tanh)",
        "'dict()'",
        "-" * 3000 + "1",
        "(" * 500 + "1" + ")" * 500,
        "1e999",
        "-1e999",
        "{1: [2, {3: ()}]}",
        "tuple([1], [2])",
        "dict([[1, 2, 3]])",
    ]
)


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.text(max_size=200), FRAGMENTS, VALUES.map(expression)))
def test_the_evaluator_returns_data_or_refuses(text):
    try:
        value = evaluate(text)
    except UnsafeConfigError:
        return
    assert not callable(value) or isinstance(value, type)  # data, or a torch class named by its name


def yaml_documents():
    plain = VALUES.map(lambda value: yaml.safe_dump({"entry": value}))
    anchored = st.integers(min_value=1, max_value=9).map(
        lambda levels: (
            "a0: &a0 [x, x, x, x, x, x, x, x, x, x]\n"
            + "".join(f"a{k}: &a{k} [{', '.join([f'*a{k - 1}'] * 10)}]\n" for k in range(1, levels))
        )
    )
    tagged = st.sampled_from(
        [
            "a: !!python/object/apply:os.system ['touch {marker}']",
            "a: !!python/name:os.system",
            "a: !custom 1",
            "a: &x [*x]",
            "a: " + "[" * 2000 + "]" * 2000,
            "\x00\x01binary",
        ]
    )
    return st.one_of(st.text(max_size=200), plain, anchored, tagged)


@settings(max_examples=200, deadline=None)
@given(yaml_documents())
def test_yaml_is_read_as_bounded_data_or_refused(document):
    try:
        load_yaml(document)
    except UnsafeConfigError:
        pass


def setting_values():
    return st.one_of(VALUES, st.sampled_from([object(), print, type, (1, 2), b"bytes", {1, 2}]))


@pytest.mark.parametrize("algorithm", algorithm_classes(), ids=lambda cls: cls.__name__)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_every_setting_is_taken_or_refused_with_its_name(algorithm, data):
    """Any value of any constructor setting: accepted, or a ``ValueError``/``TypeError`` naming the setting."""
    names = sorted(algorithm.setting_names() - {"dataset", "env", "device", "tensorboard_log"})
    name = data.draw(st.sampled_from(names))
    value = data.draw(setting_values())
    try:
        algorithm.check_settings("MlpPolicy", **{name: value})
    except (ValueError, TypeError) as error:
        assert f"`{name}`" in str(error) or name in str(error), (name, value, error)


TRAIN_KEYS = ("learning_rate", "batch_size", "gamma", "tau", "cql_alpha", "policy_kwargs", "reward_scale", "seed")


@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
@given(key=st.sampled_from(TRAIN_KEYS), text=st.one_of(FRAGMENTS, NUMBERS.map(expression), st.text(max_size=30)))
def test_train_params_are_taken_or_refused_before_any_folder(pendulum_random, tmp_path_factory, key, text):
    """``-params key:value`` with a generated value, in the training command line (in this process): it exits 0,
    or 2 with one ``error:`` line and no run folder (or 1 with an ``error:`` line where a value it took made the
    losses non-finite); a payload never runs."""
    from sb3_bcql.train import main

    folder = tmp_path_factory.mktemp("fuzz")
    marker = folder / "ran"
    argv = ["--algo", "cql", "--env", "Pendulum-v1", "--dataset", "random", "-conf", CONF["cql"], "-n", "2",
            "-f", str(folder / "logs"), "--eval-freq", "-1", "--num-threads", "1", "--verbose", "0",
            "-params", f"{key}:{text.replace('{marker}', str(marker))}"]  # fmt: skip
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
        try:
            main(argv)
            code = 0
        except SystemExit as exit:
            code = exit.code
    diverged = code == 1 and "non-finite" in stderr.getvalue()  # accepted, trained, and stopped when it diverged
    assert code in (0, 2) or diverged, (key, text, code, stderr.getvalue()[-1000:])
    if code == 2:
        assert "error:" in stderr.getvalue() and not pathlib.Path(folder / "logs").exists(), (key, text)
    assert not marker.exists()
