"""``dextairity launch``: a learner and N sim actors on one host, started as the processes
``python -m services.learner`` and ``python -m services.actor`` (launch imports neither)."""
