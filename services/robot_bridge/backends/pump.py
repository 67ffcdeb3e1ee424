"""The air pump: switched by a standard digital output of the blower arm's controller (the
original cell: DO5 through a relay), read back from the output bits the controller reports.

Usage::

    pump = ArmPump(blower_arm, cell.pump.output)   # blower_arm: see DigitalOutputs
    pump.set_pump(True); pump.pump_on()            # True once the controller reports it

Only the safety supervisor calls ``set_pump`` (the blow zone, the on-time cap).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from services.robot_bridge.devices import Blower, DeviceError
from shared.validation import ConfigError


@runtime_checkable
class DigitalOutputs(Protocol):
    """What the pump needs from the blower arm (UR5Arm offers both)."""

    def set_digital_out(self, output: int, on: bool) -> None: ...

    def digital_out(self, output: int) -> bool: ...


class ArmPump(Blower):
    """The pump on standard digital output ``output`` (0-7) of ``arm``."""

    def __init__(self, arm: DigitalOutputs, output: int) -> None:
        if not isinstance(arm, DigitalOutputs):
            raise ConfigError(
                f"ArmPump arm = {arm!r}: expected an arm with set_digital_out "
                "and digital_out (a UR5Arm)"
            )
        if isinstance(output, bool) or not isinstance(output, int) or not 0 <= output <= 7:
            raise ConfigError(
                f"ArmPump output = {output!r}: expected a standard digital output 0-7"
            )
        self.arm, self.output = arm, output
        self.name = f"pump (DO{output} of arm {getattr(arm, 'name', '?')})"

    def set_pump(self, on: bool) -> None:
        """Switch the output and wait until the controller reports it (the arm's
        DeviceTimeout otherwise)."""
        self.arm.set_digital_out(self.output, bool(on))

    def pump_on(self) -> bool:
        """The output as the controller last reported it (NotConnected when it cannot tell)."""
        try:
            return bool(self.arm.digital_out(self.output))
        except DeviceError:
            raise
        except Exception as e:  # a driver's own error: name the device
            raise DeviceError(f"{self.name}: cannot read the output: {e}") from e
