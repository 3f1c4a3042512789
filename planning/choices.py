"""Fields typed as a typing.Literal hold one of its values: one check for every frozen config
(experiments.run.config.build enforces the same when it reads a TOML table)."""

from __future__ import annotations

import dataclasses
import functools
import typing


@functools.cache
def _literal_fields(cls: type) -> tuple[tuple[str, tuple], ...]:
    hints = typing.get_type_hints(cls)
    return tuple((f.name, typing.get_args(hints[f.name])) for f in dataclasses.fields(cls)
                 if typing.get_origin(hints[f.name]) is typing.Literal)


def check_choices(config, owner: str = "") -> None:
    """Raise ValueError naming the field (``owner.field``) when a Literal-typed field of the dataclass
    instance ``config`` holds a value that is not one of its Literal's."""
    for name, choices in _literal_fields(type(config)):
        value = getattr(config, name)
        if value not in choices:
            where = f"{owner}.{name}" if owner else name
            raise ValueError(f"{where} must be one of {', '.join(map(repr, choices))}, got {value!r}")
