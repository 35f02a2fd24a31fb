"""The ``fmtvproc`` command: global options, the command list, and the one place errors are caught.

The commands load lazily: ``fmtvproc --help`` lists them from their docstrings, read from the source without
importing it, and a command imports its module (and so pandas, scipy, numba, ...) only when it is the one run."""

from __future__ import annotations

import ast
import contextlib
import difflib
import importlib
import importlib.util
import inspect
import itertools
import sys
import time
from pathlib import Path
from typing import Annotated

import typer

from fmtvproc import __version__
from fmtvproc.cli.flags import CLOSE, ClickException, FlagCommand, FlagGroup
from fmtvproc.cli.output import OPTIONS, close_progress, error, progress
from fmtvproc.errors import EXIT_BAD_INPUT, FmtvprocError, UsageError

_STARTED = time.perf_counter()  # the process's start, near enough: this module is the first the command loads

#: command name -> (module, the function, or the typer app of a command group), in the listing's order
COMMANDS = {
    "batch": ("fmtvproc.cli.batch_cmd", "batch"),
    "bsfc": ("fmtvproc.cli.bsfc_cmd", "bsfc"),
    "coastdown": ("fmtvproc.cli.coastdown_cmd", "coastdown"),
    "config": ("fmtvproc.cli.config_cmd", "app"),
    "converter": ("fmtvproc.cli.converter_cmd", "converter"),
    "decode": ("fmtvproc.cli.decode_cmd", "decode"),
    "economy": ("fmtvproc.cli.economy_cmd", "economy"),
    "fdr": ("fmtvproc.cli.fdr_cmd", "fdr"),
    "gap": ("fmtvproc.cli.gap_cmd", "gap"),
    "optimize-shifts": ("fmtvproc.cli.optimize_cmd", "optimize_shifts"),
    "report": ("fmtvproc.cli.report_cmd", "report"),
    "shifts": ("fmtvproc.cli.shifts_cmd", "shifts"),
    "simulate": ("fmtvproc.cli.simulate_cmd", "simulate"),
    "synth": ("fmtvproc.cli.synth_cmd", "synth"),
    "variants": ("fmtvproc.cli.variants_cmd", "variants"),
}


def command_help(module: str, attr: str) -> str:
    """The help ``fmtvproc --help`` lists for a command: its function's docstring, or its typer app's ``help=``,
    read from the module's source (importing it would import what the command needs)."""
    tree = ast.parse(Path(importlib.util.find_spec(module).origin).read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.FunctionDef) and node.name == attr:
            return inspect.cleandoc(ast.get_docstring(node) or "")
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == attr for t in node.targets):
            help_kw = [k.value for k in getattr(node.value, "keywords", []) if k.arg == "help"]
            return ast.literal_eval(help_kw[0]) if help_kw else ""
    raise LookupError(f"{module} has no {attr}")


def load_command(name: str):
    """The click command of ``name``, built from its module (imported now)."""
    module, attr = COMMANDS[name]
    obj = getattr(importlib.import_module(module), attr)
    if isinstance(obj, typer.Typer):
        command = typer.main.get_command(obj)
    else:
        single = typer.Typer(add_completion=False)
        single.command(name, cls=FlagCommand)(obj)
        command = typer.main.get_command(single)
    command.name = name
    return command


class LazyGroup(FlagGroup):
    """The top-level group: a command is imported when it is resolved to be run (or its help shown); the listing
    uses :func:`command_help` placeholders."""

    def list_commands(self, ctx) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx, cmd_name: str):
        if cmd_name in self.commands:
            return self.commands[cmd_name]
        if cmd_name in COMMANDS:  # listed, not run: a placeholder carrying the help only
            return FlagCommand(cmd_name, help=command_help(*COMMANDS[cmd_name]))
        return None

    def resolve_command(self, ctx, args):
        if args and args[0] in COMMANDS and args[0] not in self.commands:
            self.commands[args[0]] = load_command(args[0])
        elif args and args[0] not in COMMANDS and not args[0].startswith("-") and not ctx.resilient_parsing:
            # typer suggests among the commands loaded, and none is yet: the names close to it, from the listing
            close = difflib.get_close_matches(args[0], list(COMMANDS), n=3, cutoff=CLOSE)
            ctx.fail(f"No such command '{args[0]}'." + (f" Did you mean {' or '.join(repr(c) for c in close)}?"
                                                        if close else ""))
        return super().resolve_command(ctx, args)

    # Under --json a usage error (unknown option or command, missing or bad argument) is one JSON line on stderr
    # like any other error, not typer's box. The global options are parsed in make_context, before the callback
    # sets OPTIONS, so there --json is looked for among the arguments before the command's name; a command's own
    # arguments are parsed in invoke, after the group's, whose parsed --json then decides.

    def make_context(self, info_name, args, parent=None, **extra):
        global_args = itertools.takewhile(lambda arg: arg not in COMMANDS, args)
        with _usage_errors_as_json("--json" in global_args):
            return super().make_context(info_name, args, parent=parent, **extra)

    def invoke(self, ctx):
        with _usage_errors_as_json(bool(ctx.params.get("json_out"))):
            return super().invoke(ctx)


@contextlib.contextmanager
def _usage_errors_as_json(json_out: bool):
    """With ``json_out``, a click error raised inside is reported as JSON (:func:`output.error`, with the help to
    try) and becomes an exit with its status (2 for usage); the help that a bare group prints is left to typer."""
    try:
        yield
    except ClickException as exc:
        if not json_out or type(exc).__name__ == "NoArgsIsHelpError":
            raise
        ctx = getattr(exc, "ctx", None)
        hint = f" (try '{ctx.command_path} --help')" if ctx is not None else ""
        error(exc.format_message().rstrip(".") + hint, exc.exit_code, as_json=True)
        raise typer.Exit(exc.exit_code) from exc


app = typer.Typer(name="fmtvproc", cls=LazyGroup, no_args_is_help=True, add_completion=True,
                  pretty_exceptions_enable=False,
                  help="Proving-ground campaign processing: decode logs, fit road load, fuel map and shift "
                       "schedule, simulate and correlate. Errors: exit 2 bad input, 1 no result.")


def _version(value: bool):
    if value:
        typer.echo(f"fmtvproc {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    ctx: typer.Context,
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="print the version and exit")] = False,
    debug: Annotated[bool, typer.Option("--debug", help="show the traceback of an error")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="print the step's result summary as JSON on stdout, "
                                                             "an error as JSON on stderr")] = False,
    campaign: Annotated[str | None, typer.Option("--campaign", envvar="FMTVPROC_CAMPAIGN",
                                                 help="campaign name (sample_logs/<name>) or folder")] = None,
):
    OPTIONS.debug, OPTIONS.json, OPTIONS.campaign = debug, json_out, campaign
    # named, not defaulted, for a command that reads a campaign (synth makes one, batch takes them as arguments,
    # config reads none): a campaign that is nowhere is said so, not read as one without tests
    if campaign is not None and ctx.invoked_subcommand not in ("synth", "batch", "config", "fdr"):
        from fmtvproc.paths import campaign_paths

        paths = campaign_paths(campaign)
        if not paths.raw_dir.is_dir() and not paths.build_dir.is_dir():
            raise UsageError(f"campaign '{campaign}': no folder {paths.raw_dir} and no {paths.build_dir}",
                             hint="give --campaign (or FMTVPROC_CAMPAIGN) a campaign folder with its manifest.toml, "
                                  "or the name of one under sample_logs/")
    if ctx.invoked_subcommand and ctx.invoked_subcommand not in ("config",):
        # a stage's time, on a terminal: make shows a line per step
        ctx.call_on_close(lambda: progress(f"{ctx.invoked_subcommand}: {time.perf_counter() - _STARTED:.1f} s"))


def run(argv: list[str] | None = None) -> int:
    """Entry point: run the app, turn package errors into one ``error:`` line (a JSON object with --json) and an
    exit status.

    Usage errors (unknown option, missing argument) are reported by typer itself with exit status 2; with --json
    every error is one JSON object on stderr instead (``{"error": ..., "exit_code": ...}``)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        app(args=argv, prog_name="fmtvproc", standalone_mode=True)
    except FmtvprocError as exc:
        close_progress()
        if OPTIONS.debug or "--debug" in argv:
            raise
        error(exc.message(), exc.exit_code)
        return exc.exit_code
    except SystemExit as exc:
        close_progress()
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else EXIT_BAD_INPUT)
    finally:
        close_progress()  # an interrupt: no bar left on the terminal
    return 0


def console() -> None:
    """Console-script wrapper: exit with the status of :func:`run`."""
    sys.exit(run())


if __name__ == "__main__":
    console()
