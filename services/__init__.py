"""dextairity's services (actor, learner, robot bridge) and the ``dextairity`` CLI."""
