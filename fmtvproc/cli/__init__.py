"""Command line: one thin module per command; computation lives in the package, not here (DESIGN.md §5)."""
