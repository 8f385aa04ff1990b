"""A small base for the report dataclasses: their JSON view.

:class:`Record` gives a dataclass ``to_dict()``: its fields in declaration
order, nested records and objects with ``to_dict`` converted. Fields listed
in ``_OPTIONAL`` are left out of the dict while they are None: such a key is
present only when its quantity was computed. Code reads a report by its
attributes; the dict is for JSON files and their readers.
"""
from __future__ import annotations

from dataclasses import fields
from typing import ClassVar

__all__ = ["Record"]


class Record:
    """Mixin for a dataclass: ``to_dict`` (module docstring)."""

    _OPTIONAL: ClassVar[frozenset] = frozenset()

    def to_dict(self) -> dict:
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None and f.name in self._OPTIONAL:
                continue
            out[f.name] = value.to_dict() if hasattr(value, "to_dict") else value
        return out
