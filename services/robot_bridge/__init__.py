"""The robot bridge: the real three-arm cell behind the environment contract
(``shared.envs.contract.Environment``), driven by the same source loop as the sim actors
(``shared.acting.source.run_source(cfg, cell, role="bridge")``). The learner tells a bridge
from a sim actor only by its source id and role; tests/integration/test_services.py runs a
scripted cloth through that loop as a bridge into a learner over Zenoh.

Here so far (the hardware layer; ``bridge calibrate`` and ``bridge run`` follow):

- ``cell_file``: the cell's TOML file (addresses, placement, workspace boxes, limits,
  grippers, pump output, cameras, cloths), refused naming the field when wrong;
- ``devices``: Arm, Gripper, Blower, Camera with one job each, and the typed errors
  (NotConnected, ProtectiveStop, EmergencyStop, DeviceTimeout, OutOfLimits);
- ``safety``: the supervisor every command passes (workspace boxes on sampled path points,
  table floor, reach, clearance between tools, speed and acceleration caps with a fling
  profile, stale state, a latched software e-stop, protective-stop handling, the pump
  interlock, dry runs);
- ``backends``: UR5 through ur-rtde (read-only for checks), WSG50 over its text protocol, RG2
  on a tool output, the pump on the blower arm's DO, any OpenCV camera (a device, a stream,
  a recorded file); ``simulated``: protocol-faithful UR controllers and a WSG50 to test them;
- ``check``: ``dextairity bridge check --cell CELL.toml`` connects to every device, prints
  its state, moves nothing, and names what is wrong.
"""
