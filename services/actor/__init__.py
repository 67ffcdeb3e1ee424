"""The sim actor service: the simulated cell driven by the shared episode-source loop.

Run it with ``python -m services.actor ...`` or ``dextairity actor ...`` (the same flags).
"""
