"""``fmtvproc config``: validate the configs and show where each value comes from."""

from __future__ import annotations

from typing import Annotated

import typer

from fmtvproc import config as cfg
from fmtvproc.cli.flags import FlagCommand, FlagGroup
from fmtvproc.cli.output import OPTIONS, emit, error
from fmtvproc.config.toml_node import read_toml
from fmtvproc.errors import ConfigError, UsageError

app = typer.Typer(cls=FlagGroup, add_completion=False,
                  help="Validate configs and show the source of every value (study figure, or assumed and why).",
                  no_args_is_help=True)


@app.command("check", cls=FlagCommand)
def check(kinds: Annotated[list[str] | None, typer.Argument(help=f"kinds to check: {', '.join(cfg.KINDS)}")] = None):
    """Load every config (of the given kinds) and report any error; exit 2 if one fails."""
    kinds = kinds or list(cfg.KINDS)
    unknown = [k for k in kinds if k not in cfg.KINDS]
    if unknown:
        raise UsageError(f"unknown config kind '{unknown[0]}'", hint=f"use one of {', '.join(cfg.KINDS)}")
    rows, errors = [], []
    for kind in kinds:
        for name in cfg.available(kind):
            try:
                obj = cfg.load(kind, name)
            except ConfigError as exc:
                errors.append(exc)
                continue
            provenance = getattr(obj, "provenance", {})
            assumed = sum(1 for o in provenance.values() if o.kind == "assumed")
            rows.append({"kind": kind, "name": name, "values": len(provenance), "assumed": assumed})
    if not rows and not errors:
        raise ConfigError(f"no configs of the kinds {', '.join(kinds)} found", path=cfg.configs_root(),
                          hint="configs sit in <kind>/<name>.toml under that folder (FMTVPROC_CONFIGS, or configs/)")
    lines = [f"ok  {r['kind']:<16} {r['name']:<28} {r['values']:>3} values, {r['assumed']} assumed" for r in rows]
    emit({"ok": rows, "errors": [e.message() for e in errors]}, lines)
    if errors:
        first, *rest = errors
        if not OPTIONS.json:  # with --json they are in the summary, and stderr holds one JSON error
            for extra in rest:
                error(extra.message(), extra.exit_code)
        raise first


@app.command("show", cls=FlagCommand)
def show(kind: Annotated[str, typer.Argument(help=f"one of {', '.join(cfg.KINDS[:-1])}")],
         name: Annotated[str, typer.Argument(help="config name or path to a .toml file")],
         assumed_only: Annotated[bool, typer.Option("--assumed", help="list only the assumed values")] = False):
    """List a config's values with their source, or with the reason they are assumed."""
    if kind not in cfg.KINDS or kind == "cycles":
        raise UsageError(f"unknown config kind '{kind}'", hint=f"use one of {', '.join(cfg.KINDS[:-1])}")
    obj = cfg.load(kind, name)
    raw, _ = read_toml(obj.path)
    items = [(key, _value_at(raw, key), origin) for key, origin in obj.provenance.items()
             if not assumed_only or origin.kind == "assumed"]
    emit({"name": obj.name, "path": str(obj.path),
          "values": {k: {"value": v, "origin": o.kind, "text": o.text} for k, v, o in items}},
         [f"{obj.name} ({obj.path})"] + [f"  {key} = {_shown(value)}  ({origin})" for key, value, origin in items])


def _value_at(raw: dict, key: str):
    """The value a dotted key of the file holds as written (``{value = X, ...}`` gives X)."""
    node = raw
    for part in key.split("."):
        name, _, index = part.partition("[")  # an array of tables: variant[2]
        if not isinstance(node, dict) or name not in node:
            return None
        node = node[name]
        if index:
            i = int(index.rstrip("]"))
            if not isinstance(node, list) or i >= len(node):
                return None
            node = node[i]
    return node.get("value") if isinstance(node, dict) and "value" in node else node


def _shown(value, items: int = 6) -> str:
    """A value on one line: a long array by its first items and its length."""
    if isinstance(value, list) and len(value) > items:
        return "[" + ", ".join(map(str, value[:items])) + f", … ({len(value)} values)]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_shown(v)}" for k, v in value.items()) + "}"
    return str(value)
