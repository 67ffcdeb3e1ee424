"""The cell's device backends: the classes of ``services.robot_bridge.devices`` over the real
devices' drivers and protocols (each tested against its simulated device in
``services.robot_bridge.simulated`` or recorded data).

- ``ur5``: a UR5 (CB3) through ur_rtde (the ``robot`` extra: ``pip install -e ".[robot]"``);
- ``wsg50``: the Schunk WSG50 over its TCP text protocol;
- ``rg2``: the OnRobot RG2 on its arm's tool digital output;
- ``pump``: the air pump on the blower arm's standard digital output;
- ``opencv_camera``: any camera OpenCV opens (a device, a stream, a recorded file);
- ``realsense``: an Intel RealSense through pyrealsense2, colour and aligned depth (or its
  recording, played back by pyrealsense2).
"""

from __future__ import annotations

from services.robot_bridge.cell_file import CameraSpec
from services.robot_bridge.devices import Camera


def open_camera(name: str, spec: CameraSpec, timeout: float = 2.0) -> Camera:
    """The camera a cell file's ``[cameras.NAME]`` describes (NotConnected when it does not
    open, saying why)."""
    if spec.kind == "simulated":  # a simulated world's camera (the bridge's tests)
        from services.robot_bridge.simulated.camera import SimulatedCamera

        return SimulatedCamera(name, spec, timeout=max(timeout, 5.0))
    if spec.kind == "opencv":
        from services.robot_bridge.backends.opencv_camera import OpenCVCamera

        return OpenCVCamera(name, spec, timeout=timeout)
    from services.robot_bridge.backends.realsense import RealSenseCamera

    return RealSenseCamera(name, spec, timeout=timeout)
