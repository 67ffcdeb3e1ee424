"""Simulated devices of the real cell that speak the devices' own wire protocols, so the
bridge's backends can be tested over real sockets without the hardware.

- ``ur_controller``: a UR5 (CB3) controller on one loopback address (RTDE on 30004, the
  dashboard on 29999, the script port 30003) that the real ur_rtde client drives; one process
  per arm (``python -m services.robot_bridge.simulated.ur_controller --host 127.0.0.11``, or
  ``ControllerProcess`` from a test).
- ``wsg50``: a Schunk WSG50 speaking its TCP text protocol.
"""
