"""Settings given as text (``--set key=value``): typed config overrides and loss-term settings."""

from __future__ import annotations

import dataclasses
import typing


def parse_overrides(config_cls, pairs) -> dict:
    """``["key=value", ...]`` -> typed overrides of ``config_cls`` fields; unknown keys are refused.

    A dotted key ``term.field`` is a setting of the loss term named ``term`` (e.g. ``entropy.weight``):
    it is kept as text, to be read with the type of the term's field when the term is built
    (:func:`frugal_jax.losses.plugins.build_terms`).
    """
    fields = {f.name: f for f in dataclasses.fields(config_cls)}
    hints = typing.get_type_hints(config_cls)
    out = {}
    for pair in pairs or ():
        if "=" not in pair:
            raise ValueError(f"override {pair!r} is not key=value")
        key, value = pair.split("=", 1)
        if "." in key:
            term, _, field = key.partition(".")
            if not (term.isidentifier() and field.isidentifier()):
                raise ValueError(f"loss-term setting {key!r} is not <term>.<field>")
            out[key] = value
            continue
        if key not in fields:
            raise ValueError(f"{config_cls.__name__} has no setting {key!r} (an added loss term's is "
                             f"<term>.<field>); settings: {sorted(fields)}")
        out[key] = coerce(value, hints[key], key)
    return out


def split_term_settings(overrides: dict) -> tuple[dict, dict]:
    """(config overrides, {term: {field: value}}) of overrides that may hold dotted term settings."""
    config, terms = {}, {}
    for key, value in overrides.items():
        if "." in key:
            term, _, field = key.partition(".")
            terms.setdefault(term, {})[field] = value
        else:
            config[key] = value
    return config, terms


def coerce(text: str, hint, key: str):
    """``text`` read as the type ``hint`` (bool, int, float, str, tuples of them, optionals); text is
    kept as it is for another hint."""
    if not isinstance(text, str):  # given as a value already (Python callers)
        return text
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if type(None) in args and len(args) == 2:  # an optional setting: "none" or its other type
        return None if text.lower() == "none" else coerce(text, next(a for a in args if a is not type(None)), key)
    try:
        if hint is bool:
            if text.lower() not in ("true", "false", "1", "0"):
                raise ValueError(text)
            return text.lower() in ("true", "1")
        if origin is tuple:
            elem = typing.get_args(hint)[0]
            return tuple(elem(v) for v in text.split(",") if v.strip())
        if hint in (int, float, str):
            return hint(float(text)) if hint is int and "e" in text.lower() else hint(text)
    except ValueError:
        raise ValueError(f"setting {key}: cannot read {text!r} as {getattr(hint, '__name__', hint)}") from None
    return text
