"""Command line: one thin module per command; computation lives in the package, not here (docs/contract.md §5)."""
