"""The ``fmtvproc`` command: global options, the command list, and the one place errors are caught."""

from __future__ import annotations

import json
import sys
from typing import Annotated

import typer

from fmtvproc import __version__
from fmtvproc.cli import (
    batch_cmd,
    bsfc_cmd,
    coastdown_cmd,
    config_cmd,
    decode_cmd,
    economy_cmd,
    fdr_cmd,
    gap_cmd,
    optimize_cmd,
    report_cmd,
    shifts_cmd,
    simulate_cmd,
    synth_cmd,
    variants_cmd,
)
from fmtvproc.cli.output import OPTIONS
from fmtvproc.errors import EXIT_BAD_INPUT, FmtvprocError

app = typer.Typer(name="fmtvproc", no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
                  help="Proving-ground campaign processing: decode logs, fit road load, fuel map and shift "
                       "schedule, simulate and correlate. Errors: exit 2 bad input, 1 no result.")
app.add_typer(config_cmd.app, name="config")
app.command("batch")(batch_cmd.batch)
app.command("bsfc")(bsfc_cmd.bsfc)
app.command("coastdown")(coastdown_cmd.coastdown)
app.command("decode")(decode_cmd.decode)
app.command("economy")(economy_cmd.economy)
app.command("fdr")(fdr_cmd.fdr)
app.command("gap")(gap_cmd.gap)
app.command("optimize-shifts")(optimize_cmd.optimize_shifts)
app.command("report")(report_cmd.report)
app.command("shifts")(shifts_cmd.shifts)
app.command("simulate")(simulate_cmd.simulate)
app.command("synth")(synth_cmd.synth)
app.command("variants")(variants_cmd.variants)


def _version(value: bool):
    if value:
        typer.echo(f"fmtvproc {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="print the version and exit")] = False,
    debug: Annotated[bool, typer.Option("--debug", help="show the traceback of an error")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="print the step's result summary as JSON")] = False,
    campaign: Annotated[str | None, typer.Option("--campaign", envvar="FMTVPROC_CAMPAIGN",
                                                 help="campaign name (sample_logs/<name>) or folder")] = None,
):
    OPTIONS.debug, OPTIONS.json, OPTIONS.campaign = debug, json_out, campaign


def run(argv: list[str] | None = None) -> int:
    """Entry point: run the app, turn package errors into one ``error:`` line and an exit status.

    Usage errors (unknown option, missing argument) are reported by typer itself with exit status 2."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        app(args=argv, prog_name="fmtvproc", standalone_mode=True)
    except FmtvprocError as exc:
        if OPTIONS.debug or "--debug" in argv:
            raise
        sys.stderr.write(f"error: {exc.message()}\n")
        if OPTIONS.json:  # a script reading the JSON summary reads the error there too
            sys.stdout.write(json.dumps({"error": exc.message(), "exit_code": exc.exit_code}) + "\n")
        return exc.exit_code
    except SystemExit as exc:
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else EXIT_BAD_INPUT)
    return 0


def console() -> None:
    """Console-script wrapper: exit with the status of :func:`run`."""
    sys.exit(run())


if __name__ == "__main__":
    console()
