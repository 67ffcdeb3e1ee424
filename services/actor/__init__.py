"""The actor service (arrives with its issue)."""
