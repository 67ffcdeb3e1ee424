"""The cell's device backends: the classes of ``services.robot_bridge.devices`` over the real
devices' drivers and protocols (each tested against its simulated device in
``services.robot_bridge.simulated``).

- ``ur5``: a UR5 (CB3) through ur_rtde (the ``robot`` extra: ``pip install -e ".[robot]"``);
- ``wsg50``: the Schunk WSG50 over its TCP text protocol;
- ``rg2``: the OnRobot RG2 on its arm's tool digital output.
"""
