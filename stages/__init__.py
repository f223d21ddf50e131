"""Pipeline stages: one module per stage, each with ``run(ws, params) -> Artifact``.

Stages read input artifacts, call the library (``ltcli``) and write one output artifact; they
never import one another and meet only through artifacts on disk. Only ``ltcli/cli.py`` imports
this package.
"""
