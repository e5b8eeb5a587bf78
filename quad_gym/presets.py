"""One resolver for the env's preset-or-spec arguments: ``sensors=``, ``wind=``, ``vehicle=``, ``randomize=``.

Each takes None (its default preset), an instance of its spec class, a preset name, or a dict of
fields (most with ``"preset"`` to start from); :func:`resolve_preset` is that rule once, each module
passes its presets and how a dict becomes a spec.
"""

from __future__ import annotations

import dataclasses

__all__ = ["resolve_preset", "replace_fields"]


def replace_fields(param: str, fields: dict, base, make):
    """A dict of a dataclass spec's fields as that spec: ``make(fields["preset"])`` (else ``base``) with
    the other fields replaced; an unknown field is a one-line ``ValueError`` naming ``param``."""
    fields = dict(fields)
    start = make(fields.pop("preset")) if "preset" in fields else base
    names = {f.name for f in dataclasses.fields(start)}
    unknown = set(fields) - names
    if unknown:
        raise ValueError(f"{param}: unknown field(s) {sorted(unknown)}; allowed: {sorted(names)}")
    return dataclasses.replace(start, **fields)


def resolve_preset(param: str, value, spec_type: type, presets: dict, *, default: str | None = None, from_dict=None,
                   other=None, error: type = ValueError):
    """``value`` as a ``spec_type``: None gives ``presets[default]`` (when there is a default), an instance
    itself, a name its preset (else a one-line ``ValueError`` naming ``param`` and the presets), a dict
    ``from_dict(fields)``; ``other(value)`` may resolve another form (None: not its form). Anything else
    raises ``error`` naming ``param`` and what it takes."""
    if value is None and default is not None:
        return presets[default]
    if isinstance(value, spec_type):
        return value
    if isinstance(value, str):
        if value not in presets:
            raise ValueError(f"{param}: unknown preset {value!r}; allowed: {list(presets)}")
        return presets[value]
    if other is not None:
        spec = other(value)
        if spec is not None:
            return spec
    if isinstance(value, dict) and from_dict is not None:
        return from_dict(dict(value))
    takes = ("None, " if default is not None else "") + f"a preset name {list(presets)}"
    takes += (", a number" if other is not None else "") + f", a dict or a {spec_type.__name__}"
    raise error(f"{param} must be {takes}, got {type(value).__name__}")
