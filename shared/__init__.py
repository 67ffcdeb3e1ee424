"""dextairity's library: simulation, environments, policies, schema, transport, recording, viz.

Services import from here; nothing here imports from ``services``.
"""
