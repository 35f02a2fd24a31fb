"""The house's layers (issue 20, docs/contract.md §7): a module imports only from its own layer or the ones below,
at module level or inside a function. The few upward imports that remain are listed with their reason; any other
fails this test, so the graph can only get simpler."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "fmtvproc"

#: bottom up; a module's layer is that of its top-level name under fmtvproc
LAYERS = (
    ("base", ("__init__", "errors", "constants", "units", "progress", "lag", "hac", "atomic")),
    ("config", ("config",)),
    ("io", ("artifacts", "paths", "canlog", "j1939", "toml_out")),
    ("decode", ("decode",)),
    ("sim", ("sim", "fdr", "cycle_alignment")),
    ("estimators and studies", ("fitted_io", "coastdown", "bsfc", "shifts", "economy", "converter", "optimize",
                                "variants", "gap", "gap_joint")),
    ("emulator", ("synth",)),
    ("presentation", ("plots", "report", "report_render")),
    ("stages", ("stages",)),
    ("pipeline", ("pipeline", "batch")),
    ("cli", ("cli",)),
)
RANK = {name: i for i, (_, names) in enumerate(LAYERS) for name in names}

#: (importing module, imported module): why it is still there
ALLOWED_UP = {
    ("fmtvproc.config", "fmtvproc.sim.model"):
        "config.load('models', ...) hands a model config to the simulator's loader, imported when called",
    ("fmtvproc.config.fuel_map", "fmtvproc.artifacts"):
        "a model config may name the bsfc stage's fuel-map artifact instead of a TOML map",
}


def _module(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _rank(module: str) -> int | None:
    parts = module.split(".")
    if parts[0] != "fmtvproc":
        return None
    return RANK.get(parts[1] if len(parts) > 1 else "__init__")


def _imports(path: Path):
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module, node.lineno
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno


def test_every_module_has_a_layer():
    missing = [_module(p) for p in PACKAGE.rglob("*.py") if _rank(_module(p)) is None]
    assert not missing, f"give these modules a layer in tests/test_layers.py: {missing}"


def test_no_import_runs_up_a_layer():
    upward = []
    for path in sorted(PACKAGE.rglob("*.py")):
        me = _module(path)
        for target, line in _imports(path):
            rank = _rank(target)
            if rank is not None and rank > _rank(me) and (me, target) not in ALLOWED_UP:
                upward.append(f"{path.relative_to(PACKAGE.parent)}:{line}: {me} ({LAYERS[_rank(me)][0]}) imports "
                              f"{target} ({LAYERS[rank][0]})")
    assert not upward, "imports up a layer:\n" + "\n".join(upward)


def test_the_allowed_upward_imports_are_still_there():
    """An entry of ALLOWED_UP that no module needs any more is removed, so the list says what is left."""
    found = {(_module(p), target) for p in PACKAGE.rglob("*.py") for target, _ in _imports(p)}
    assert set(ALLOWED_UP) <= found, sorted(set(ALLOWED_UP) - found)


def test_no_function_over_100_lines_but_the_compiled_kernels():
    """Issue 20: a function of more than 100 lines does several jobs; the numba kernels (one loop over the time
    steps each, compiled) are the exception. Counted from ``def`` to the last line, docstring included."""
    long = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.end_lineno - node.lineno + 1 > 100:
                compiled = any("njit" in ast.unparse(d) or "numba" in ast.unparse(d) for d in node.decorator_list)
                if not compiled:
                    long.append(f"{path.relative_to(PACKAGE.parent)}:{node.lineno} {node.name} "
                                f"({node.end_lineno - node.lineno + 1} lines)")
    assert not long, "functions over 100 lines:\n" + "\n".join(long)


def test_every_name_the_pipelines_scripts_import_from_fmtvproc_exists():
    """`make bench`'s coast-down section imported ``read_run`` from the command's module after issue 20 had moved
    it to ``fmtvproc.stages.coastdown``, and the whole bench stopped there. The scripts under pipelines/ run
    rarely (the bench takes 25 min), so every ``from fmtvproc... import name`` in them, at module level or inside a
    function, is resolved here."""
    import importlib

    scripts = sorted((PACKAGE.parent / "pipelines").glob("*.py"))
    assert scripts
    missing = []
    for script in scripts:
        for node in ast.walk(ast.parse(script.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "fmtvproc":
                module = importlib.import_module(node.module)
                for alias in node.names:
                    if not hasattr(module, alias.name):
                        try:
                            importlib.import_module(f"{node.module}.{alias.name}")
                        except ImportError:
                            missing.append(f"{script.name}:{node.lineno}: {node.module}.{alias.name}")
    assert not missing, missing
