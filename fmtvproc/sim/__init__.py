"""Vehicle simulation: the study's GT-Drive model replaced (study §5-§7).

``params`` turns configs into the flat parameter set of one vehicle model, ``effects`` are the composable model
terms that modify it, ``kernel`` holds the compiled forward (driver PID) and kinematic (backward) solvers, and
``simulate`` runs a drive cycle and returns a trace on the docs/contract.md §4 schema. ``coastdown`` is the neutral
coast-down of a road-load model. ``fitted`` puts a campaign's fitted parameters into a model and draws their
uncertainty; ``assumptions`` is what the model assumes and the campaign does not measure, with its spreads.
"""
