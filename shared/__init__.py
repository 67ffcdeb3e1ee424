"""dextairity's library, in layers that import downward only (pyproject.toml,
``[tool.importlinter]``): validation, options, seeds and runs; the message schema; the
simulator and the episode recorder; the environments; the policies; learning; transport;
viewing; evaluation; the episode-source loop and the benchmarks.

Services import from here; nothing here imports from ``services``.
"""
