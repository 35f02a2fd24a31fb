"""On/off flags in the help without a value type: typer 0.29 prints ``--json <bool>`` as if the flag took a value
(issue 23). Every fmtvproc command and group is one of these classes."""

from __future__ import annotations

from typer.core import TyperCommand, TyperGroup


def _untyped(params: list) -> list:
    for param in params:
        if getattr(param, "is_flag", False) and param.metavar is None:
            param.metavar = ""  # the help shows the metavar in place of the type; a flag has none
    return params


class FlagCommand(TyperCommand):
    def get_params(self, ctx) -> list:
        return _untyped(super().get_params(ctx))


class FlagGroup(TyperGroup):
    def get_params(self, ctx) -> list:
        return _untyped(super().get_params(ctx))
