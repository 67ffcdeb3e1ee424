"""The cell's devices, one job each, and the errors they raise.

Usage::

    arm.state()                     # ArmState: readable while disconnected (connected=False)
    arm.move_linear(path, speed=0.3, acc=1.0)
    gripper.close(); blower.set_pump(True); camera.frame()

Backends (UR5 through ur-rtde, WSG50 over its text protocol, RG2 through a tool output, the
pump through a standard digital output, RealSense, OpenCV) implement these classes; the
safety supervisor (``safety.Supervisor``) stands in front of them and is the only caller of
their motion and output methods. Every failure is one of the typed errors below, so the
bridge can tell an operator what happened and what to do.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt


class DeviceError(RuntimeError):
    """A device did not do what it was asked; the message names the device."""


class NotConnected(DeviceError):
    """The device is not (or no longer) reachable."""


class ProtectiveStop(DeviceError):
    """The controller stopped the arm (a collision or a limit): the operator unlocks it."""


class EmergencyStop(DeviceError):
    """An emergency stop, physical or the bridge's latched software e-stop."""


class ProgramStopped(DeviceError):
    """The arm's control program is not running (a watchdog stopped it, or it was never
    started): the operator restarts it (the backend's recover)."""


class DeviceTimeout(DeviceError):
    """No answer within the time allowed."""


class OutOfLimits(DeviceError):
    """A command the safety supervisor refused (nothing was sent); the message says which
    limit, the value and the bound."""


@dataclass(frozen=True)
class ArmState:
    """An arm's last known state. ``received``: this host's monotonic time of it (the
    supervisor refuses motion on state older than the cell file's ``max_state_age``)."""

    name: str
    connected: bool
    q: tuple[float, ...]
    """Joint angles, rad."""
    tcp: tuple[float, float, float]
    """The tool tip in the cell frame, m."""
    received: float
    protective_stop: bool = False
    emergency_stop: bool = False
    program_running: bool = True


class Arm(abc.ABC):
    """One UR5: state, linear and joint moves, stop, digital outputs."""

    name: str

    @abc.abstractmethod
    def state(self) -> ArmState:
        """The last known state; never raises (``connected`` says whether it is live)."""

    @abc.abstractmethod
    def move_linear(
        self,
        path: npt.NDArray[np.float64],
        speed: float,
        acc: float,
        orientation: npt.NDArray[np.float64] | None = None,
    ) -> None:
        """Move the tool tip through ``path`` ((N, 3) points, cell frame), blocking; the tool
        pointing down, or turned as ``orientation`` (3 x 3, the tool's axes in the cell frame:
        the blower's nozzle)."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Decelerate to a stop now (also when no move is running)."""

    @abc.abstractmethod
    def set_digital_out(self, output: int, on: bool) -> None:
        """Set a standard digital output."""

    def heartbeat(self) -> None:  # noqa: B027 - a no-op unless the backend has a watchdog
        """Called every control cycle by the supervisor: kick the controller's watchdog, if
        the backend set one (the controller stops the arm itself when the bridge falls
        silent)."""

    def unreachable(self, path: npt.NDArray[np.float64], orientation=None) -> str:
        """Why the tool tip cannot be put at each point of ``path`` ((N, 3) cell frame, the
        tool down or with its axes ``orientation``) by the arm's kinematics, "" when it can
        (or when the backend has no kinematic model)."""
        return ""


class Gripper(abc.ABC):
    name: str

    @abc.abstractmethod
    def close(self) -> None:
        """Close on the cloth (blocking until it holds or is shut)."""

    @abc.abstractmethod
    def open(self) -> None:
        """Open fully."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop any motion now."""


class Blower(abc.ABC):
    """The air pump on the blower arm's digital output."""

    @abc.abstractmethod
    def set_pump(self, on: bool) -> None: ...

    @abc.abstractmethod
    def pump_on(self) -> bool:
        """Whether the pump is on (the output's state as the controller reports it)."""


@dataclass(frozen=True)
class Frame:
    rgb: npt.NDArray[np.uint8]
    depth: npt.NDArray[np.float32] | None
    """Depth in m (None for a colour-only camera)."""
    stamp: float


class Camera(abc.ABC):
    name: str

    @abc.abstractmethod
    def frame(self) -> Frame:
        """The newest frame (DeviceTimeout when none arrives in time)."""

    def close(self) -> None:  # noqa: B027 - a no-op unless the backend holds a device
        """Release the device."""
