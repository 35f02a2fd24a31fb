"""What every fmtvproc command and group shares (each is one of these classes, the lazily loaded ones too):

- on/off flags in the help without a value type: typer 0.29 prints ``--json <bool>`` as if the flag took a value;
- an unknown option suggests only the options close to it: typer's parser compares the names with their ``--``,
  which alone makes ``--bogus`` 0.67 alike ``--out`` (difflib's ratio, cutoff 0.6), so ``simulate --bogus``
  answered "Possible options: --out" (issue 23)."""

from __future__ import annotations

from difflib import get_close_matches

from typer.core import TyperCommand, TyperGroup

try:  # typer 0.29 carries its own copy of click; older versions use click itself
    from typer._click.exceptions import ClickException, NoSuchOption  # noqa: F401 (ClickException: for main)
except ImportError:  # pragma: no cover
    from click.exceptions import ClickException, NoSuchOption  # noqa: F401

#: how alike an unknown option's name and a known one must be to be suggested: difflib's and click's cutoff
CLOSE = 0.6


def _untyped(params: list) -> list:
    for param in params:
        if getattr(param, "is_flag", False) and param.metavar is None:
            param.metavar = ""  # the help shows the metavar in place of the type; a flag has none
    return params


def close_options(name: str, options: list[str]) -> list[str]:
    """The long ``options`` whose names without their dashes are at least :data:`CLOSE` alike ``name``'s."""
    by_stem = {option.lstrip("-"): option for option in options if option.startswith("--")}
    return [by_stem[stem] for stem in get_close_matches(name.lstrip("-"), list(by_stem), cutoff=CLOSE)]


def _parse_args(command, parse, ctx, args: list) -> list:
    try:
        return parse(ctx, args)
    except NoSuchOption as exc:
        names = [n for p in command.get_params(ctx) if p.param_type_name == "option" for n in p.opts + p.secondary_opts]
        exc.possibilities = close_options(exc.option_name, names)
        raise


class FlagCommand(TyperCommand):
    def get_params(self, ctx) -> list:
        return _untyped(super().get_params(ctx))

    def parse_args(self, ctx, args: list) -> list:
        return _parse_args(self, super().parse_args, ctx, args)


class FlagGroup(TyperGroup):
    def get_params(self, ctx) -> list:
        return _untyped(super().get_params(ctx))

    def parse_args(self, ctx, args: list) -> list:
        return _parse_args(self, super().parse_args, ctx, args)
