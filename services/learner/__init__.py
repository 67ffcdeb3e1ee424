"""The learner service (arrives with its issue)."""
