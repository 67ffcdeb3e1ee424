"""The learner service (``service.py``: over Zenoh, for any number of actors and bridges) and
the in-process trainer (``inprocess.py``: one actor and the learner in one process)."""
