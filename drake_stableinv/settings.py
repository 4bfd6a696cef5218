"""Typed settings: frozen dataclasses loaded from JSON objects by one helper.

The pattern of Drake's ``yaml_load_typed`` (as in ``manipulation/station.py``): a settings type is
a frozen dataclass with defaults; :func:`LoadTyped` checks the keys of a JSON object against its
fields, converts lists to tuples and nested objects to nested dataclasses by the fields' types,
and constructs it, so that the dataclass's own ``__post_init__`` validates and normalizes the
values (a robot's gains, a chapter's options).  No per-type parser.
"""

import dataclasses
import typing
from collections.abc import Mapping

__all__ = ["LoadTyped"]


def _Convert(value, annotation):
    if dataclasses.is_dataclass(annotation) and isinstance(value, Mapping):
        return _Load(annotation, value)
    if isinstance(value, list):
        return tuple(_Convert(v, None) for v in value)
    return value


def _Load(cls, data):
    fields = [f for f in dataclasses.fields(cls) if f.init]
    valid = [f.name for f in fields]
    unknown = sorted(set(data) - set(valid))
    if unknown:
        raise ValueError(f"unknown keys {unknown}; valid keys: {valid}")
    try:
        hints = typing.get_type_hints(cls)
    except (NameError, TypeError):
        hints = {}
    return cls(**{k: _Convert(v, hints.get(k)) for k, v in data.items()})


def LoadTyped(settings_type, data, *, name: str):
    """An instance of the dataclass ``settings_type`` from the JSON object ``data``.

    Parameters
    ----------
    settings_type : type
        A (frozen) dataclass whose fields all have defaults; its ``__post_init__`` validates.
    data : Mapping or None
        Field name -> value (numbers, strings, lists, nested objects); missing keys keep the
        defaults; None gives ``settings_type()``.
    name : str
        What the object is, for messages (e.g. ``"--gains"``).

    Returns
    -------
    settings_type instance

    Raises
    ------
    ValueError
        ``data`` is not an object, has keys that are not fields (the message lists the valid
        ones), or a value the dataclass rejects; the message starts with ``name``.
    """
    if data is None:
        return settings_type()
    if not isinstance(data, Mapping):
        raise ValueError(f"{name}: expected a JSON object, got {type(data).__name__}")
    try:
        return _Load(settings_type, data)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: {err}") from err
