"""The right gripper: an OnRobot RG2 switched by its arm's tool digital output (output on:
close, off: open; the original cell used tool DO0). There is no feedback on that wire, so
each command waits ``actuation_s`` for the fingers to get there.

Usage::

    g = RG2Gripper.from_spec("right", cell.grippers["right"], arm)   # arm: see ToolOutputs
    g.close(); g.open()
    g.stop()             # ends a close()/open() wait at once (the output stays as it is)
    g.state()            # RG2State: the output last set, and when

The arm is any object with the small protocol ``ToolOutputs``::

    set_tool_digital_out(output: int, on: bool) -> object

(the UR5 backend offers it through ur_rtde's ``setToolDigitalOut``). A DeviceError it
raises passes through; any other exception, or a return of exactly ``False`` (ur_rtde's
"not done"), becomes a DeviceError naming the gripper and the output.

The RG2 cannot be stopped mid-stroke through an on/off output: ``stop()`` leaves the output
(it neither drops what it holds nor grips), and a close() or open() it cuts short raises
DeviceError (the fingers may still be moving).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from services.robot_bridge.cell_file import GripperSpec
from services.robot_bridge.devices import DeviceError, Gripper
from shared.validation import ConfigError


@runtime_checkable
class ToolOutputs(Protocol):
    """What the RG2 needs from its arm: set one of the tool's digital outputs."""

    def set_tool_digital_out(self, output: int, on: bool) -> object: ...


@dataclass(frozen=True)
class RG2State:
    """The RG2's last commanded state (there is no feedback)."""

    name: str
    closed: bool | None
    """The output last set: True closed, False open, None not set yet."""
    since: float
    """This host's monotonic time it was set (0.0: never)."""
    settled: bool
    """Whether ``actuation_s`` has passed since (the fingers should be there)."""


class RG2Gripper(Gripper):
    """An RG2 on tool digital output ``output`` (0 or 1) of ``arm``; every command waits
    ``actuation_s`` s (a full stroke of the RG2 is about 1 s)."""

    def __init__(
        self, name: str, arm: ToolOutputs, output: int = 0, actuation_s: float = 1.0
    ) -> None:
        if not isinstance(arm, ToolOutputs):
            raise ConfigError(f"RG2Gripper {name} arm = {type(arm).__name__}: expected an "
                              "object with set_tool_digital_out(output, on) (the arm the RG2 "
                              "is on)")  # fmt: skip
        if isinstance(output, bool) or output not in (0, 1):
            raise ConfigError(f"RG2Gripper {name} output = {output!r}: expected 0 or 1 (a UR "
                              "tool digital output)")  # fmt: skip
        if (isinstance(actuation_s, bool) or not isinstance(actuation_s, int | float)
                or not math.isfinite(actuation_s) or not 0 <= actuation_s <= 10):  # fmt: skip
            raise ConfigError(f"RG2Gripper {name} actuation_s = {actuation_s!r}: expected "
                              "0-10 s (how long the fingers take)")  # fmt: skip
        self.name, self.arm, self.output = name, arm, output
        self.actuation_s = float(actuation_s)
        self._closed: bool | None = None
        self._since = 0.0
        self._stopped = threading.Event()
        self._lock = threading.Lock()

    @classmethod
    def from_spec(cls, name: str, spec: GripperSpec, arm: ToolOutputs, **kw) -> RG2Gripper:
        """From the cell file's ``[grippers.NAME]`` (``tool_output``); ``kw``: actuation_s."""
        if spec.kind != "rg2":
            raise ConfigError(f"grippers.{name}.kind = {spec.kind!r}: expected 'rg2' for an "
                              "RG2Gripper")  # fmt: skip
        return cls(name, arm, spec.tool_output, **kw)

    def state(self) -> RG2State:
        """The output last set; never raises."""
        settled = self._closed is not None and time.monotonic() - self._since >= self.actuation_s
        return RG2State(self.name, self._closed, self._since, settled)

    def close(self) -> None:
        """Output on, then wait for the fingers to close."""
        self._actuate(True)

    def open(self) -> None:
        """Output off, then wait for the fingers to open."""
        self._actuate(False)

    def stop(self) -> None:
        """End any close()/open() wait now; the output stays as it is."""
        self._stopped.set()

    def _actuate(self, on: bool) -> None:
        what = "close" if on else "open"
        with self._lock:
            self._stopped.clear()
            try:
                ok = self.arm.set_tool_digital_out(self.output, on)
            except DeviceError:
                raise
            except Exception as e:
                raise DeviceError(f"gripper {self.name} (RG2 on tool output {self.output}): "
                                  f"{what}: setting the output failed ({e})") from e  # fmt: skip
            if ok is False:
                raise DeviceError(f"gripper {self.name} (RG2 on tool output {self.output}): "
                                  f"{what}: the arm did not set the output to {on}")  # fmt: skip
            self._closed, self._since = on, time.monotonic()
            if self._stopped.wait(self.actuation_s):
                raise DeviceError(f"gripper {self.name} (RG2 on tool output {self.output}): "
                                  f"{what} cut short by stop() after "
                                  f"{time.monotonic() - self._since:.2f} s of {self.actuation_s}"
                                  " s: the fingers may still be moving")  # fmt: skip
