"""The cloth-unfolding task on top of the simulator: the robot cell, primitives and policies."""
