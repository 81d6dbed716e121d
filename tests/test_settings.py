"""Each algorithm's own settings are declared once, in its constructor's signature with their ranges
(:mod:`sb3_bcql.common.settings`): documented in its docstring, checked from the declaration, stored, re-checked on
load."""

from __future__ import annotations

import dataclasses
import inspect
import math
import re

import pytest

from sb3_bcql import FQE
from sb3_bcql.accel import SpeedOptions
from sb3_bcql.common.offline import OfflineAlgorithm, _base_keywords
from sb3_bcql.common.settings import Number, declared_checks
from sb3_bcql.evaluation.ope.policies import FQEPolicy
from sb3_bcql.registry import algorithm_classes

CLASSES = [OfflineAlgorithm, *algorithm_classes(), FQE]
#: constructor parameters that are no hyperparameters with a range: what to learn from and where, the logs, a
#: private switch, the speed options (checked by SpeedOptions), BCQL's reference (checked when the model is built,
#: since a loaded model rebuilds it from its weights)
UNRANGED = {
    "self", "policy", "env", "dataset", "_init_setup_model", "kwargs", "tensorboard_log", "device",
    *(field.name for field in dataclasses.fields(SpeedOptions)), "reference_policy",
}  # fmt: skip


def declaring(cls: type) -> type:
    """The class whose constructor ``cls`` runs first: itself, or a mixin that declares the settings it adds
    (BCQL's boundary settings are :class:`~sb3_bcql.bcql.boundary.BoundaryTermMixin`'s)."""
    return next(klass for klass in cls.__mro__ if "__init__" in klass.__dict__)


def own_parameters(cls: type) -> list[str]:
    """The parameters ``cls``'s constructor adds to its parents' (all of them for the base)."""
    names = list(inspect.signature(declaring(cls).__dict__["__init__"]).parameters)
    inherited = set() if cls is OfflineAlgorithm else set(_base_keywords())
    return [name for name in names if name not in UNRANGED and name not in inherited]


@pytest.mark.parametrize("cls", CLASSES, ids=lambda cls: cls.__name__)
def test_every_own_setting_is_declared_with_its_range_and_documented(cls):
    own = own_parameters(cls)
    assert own, cls
    assert list(declared_checks(declaring(cls))) == own  # each with a range, none declared elsewhere
    documented = re.findall(r":param (\w+):", declaring(cls).__doc__)
    assert set(own) <= set(documented), set(own) - set(documented)
    # and every documented parameter is one of the class's (or, for a subclass that passes the rest on, its base's)
    parameters = {name for klass in cls.__mro__ if "__init__" in klass.__dict__ for name in own_or_all(klass)}
    assert set(documented) <= parameters, set(documented) - parameters


def own_or_all(cls: type) -> list[str]:
    return list(inspect.signature(cls.__dict__["__init__"]).parameters)


@pytest.mark.parametrize("cls", CLASSES[1:], ids=lambda cls: cls.__name__)
def test_every_declared_setting_is_stored_and_refuses_a_value_of_no_kind(cls):
    model = (
        FQE(FQEPolicy, None, _init_setup_model=False) if cls is FQE else cls("MlpPolicy", None, _init_setup_model=False)
    )
    for name, check in declared_checks(declaring(cls)).items():
        default = inspect.signature(declaring(cls).__dict__["__init__"]).parameters[name].default
        # stored under its own name, as given (keyword dicts as a dict of their own, the boundary term's form as
        # the backbone's default form)
        expected = {} if default is None and name.endswith("_kwargs") else default
        if name == "boundary_entropy_estimator":
            expected = cls._default_boundary_term
        assert getattr(model, name) == expected, name
        with pytest.raises((ValueError, TypeError), match=re.escape(name)):
            cls.check_settings(**{name: object()})
        if isinstance(check, Number) and not check.allow_infinite:
            with pytest.raises(ValueError, match=re.escape(name)):
                cls.check_settings(**{name: math.nan})
