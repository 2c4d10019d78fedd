"""Loss terms named by text: ``module:Class`` or ``path/to/file.py:Class`` (the command line's ``--loss``).

A term class is an ``eqx.Module`` following :mod:`frugal_jax.losses.terms`; its fields are set by
``--set <name>.<field>=<value>``, read with the field's type (a ``jax.Array`` field, such as the
weight, reads a float).
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import re
import sys
import typing
from pathlib import Path

import equinox as eqx

from ..settings import coerce
from .terms import as_weight


def term_class(spec: str) -> type:
    """The class a ``module:Class`` or ``file.py:Class`` spec names (one clear error if it cannot)."""
    module_name, sep, qualname = spec.rpartition(":")
    if not sep or not module_name or not qualname:
        raise ValueError(f"loss {spec!r}: expected module:Class or path/to/file.py:Class")
    if module_name.endswith(".py"):
        path = Path(module_name)
        if not path.is_file():
            raise FileNotFoundError(f"loss {spec!r}: {path}: no such file")
        name = "frugal_jax_user_" + re.sub(r"\W", "_", str(path.resolve()))
        module = sys.modules.get(name)
        if module is None:
            loader = importlib.util.spec_from_file_location(name, path)
            module = importlib.util.module_from_spec(loader)
            sys.modules[name] = module  # before running it: dataclasses look their module up there
            try:
                loader.loader.exec_module(module)
            except Exception as e:  # the user's file failed: say which and why, in one line
                del sys.modules[name]
                raise ValueError(f"loss {spec!r}: running {path} failed: {type(e).__name__}: {e}") from None
    else:
        added = str(Path.cwd()) not in sys.path
        if added:  # a module beside the user's working folder, as `python -m` would find it
            sys.path.insert(0, str(Path.cwd()))
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as e:
            raise ValueError(f"loss {spec!r}: cannot import {module_name!r} ({e})") from None
        finally:
            if added:
                sys.path.remove(str(Path.cwd()))
    obj = module
    for part in qualname.split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            raise ValueError(f"loss {spec!r}: {module_name} has no {qualname!r}")
    if not isinstance(obj, type):
        raise ValueError(f"loss {spec!r}: {qualname} is not a class")
    return obj


def term_spec(term) -> str:
    """``module:Class`` of a term object (what config.json records of a term given in Python)."""
    cls = type(term)
    return f"{cls.__module__}:{cls.__qualname__}"


def default_name(class_name: str) -> str:
    """A term's name from its class name: ``RayEntropy`` -> ``ray_entropy``."""
    return re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", class_name).lower()


def build_term(name: str, spec: str, settings: dict):
    """An instance of the class ``spec`` names, its fields read from the text ``settings``."""
    cls = term_class(spec)
    if not (isinstance(cls, type) and issubclass(cls, eqx.Module)):
        raise ValueError(f"loss {name}={spec}: {cls.__name__} is not an equinox Module")
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(settings) - fields)
    if unknown:
        raise ValueError(f"loss {name}={spec}: {cls.__name__} has no field {unknown}; fields: {sorted(fields)}")
    if "weight" not in fields:
        raise ValueError(f"loss {name}={spec}: {cls.__name__} has no weight field")
    hints = typing.get_type_hints(cls)
    values = {k: coerce(v, hints.get(k, float), f"{name}.{k}") for k, v in settings.items()}
    for k, v in values.items():
        if isinstance(v, str) and hints.get(k) is not str:  # a jax.Array field (the weight): a number
            try:
                values[k] = float(v)
            except ValueError:
                raise ValueError(f"setting {name}.{k}: cannot read {v!r} as a number") from None
    try:
        return cls(**values)
    except TypeError as e:
        raise ValueError(f"loss {name}={spec}: cannot build {cls.__name__} from {settings} ({e}); "
                         f"set its fields with --set {name}.<field>=<value>") from None


def build_terms(specs: dict, settings: dict, objects: dict | None = None) -> dict:
    """The user's terms: ``specs`` name -> ``module:Class`` built with ``settings`` (name -> {field: text}),
    and ``objects`` (terms given as objects; a setting of theirs may only be ``weight``)."""
    objects = dict(objects or {})
    unknown = sorted(set(settings) - set(specs) - set(objects))
    if unknown:
        raise ValueError(f"settings for loss terms {unknown}, which the run does not add (its added terms: "
                         f"{sorted({**specs, **objects})}; add one with --loss NAME=module:Class)")
    terms = {name: build_term(name, spec, settings.get(name, {})) for name, spec in specs.items()}
    for name, term in objects.items():
        extra = sorted(set(settings.get(name, {})) - {"weight"})
        if extra:
            raise ValueError(f"loss term {name!r} was given as an object: only its weight can be set, not {extra}")
        if "weight" in settings.get(name, {}):
            term = eqx.tree_at(lambda t: t.weight, term, as_weight(float(settings[name]["weight"])))
        terms[name] = term
    return terms


def parse_loss(text: str) -> tuple[str, str]:
    """``[name=]module:Class`` -> (name, spec); the name defaults to the class name in snake case."""
    name, sep, spec = text.partition("=")
    if not sep:
        name, spec = "", text
    if name and not name.isidentifier():
        raise ValueError(f"--loss {text!r}: the name {name!r} must be an identifier")
    if ":" not in spec:
        raise ValueError(f"--loss {text!r}: expected [name=]module:Class or [name=]path/to/file.py:Class")
    return name or default_name(spec.rpartition(":")[2].split(".")[-1]), spec
