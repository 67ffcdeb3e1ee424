"""The robot_bridge service (arrives with its issue)."""
