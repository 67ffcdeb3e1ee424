"""The safety supervisor: the only way the bridge moves an arm, works a gripper or runs the pump.

Usage::

    sup = Supervisor(cell_file, arms, grippers, blower)          # dry_run=True sends nothing
    sup.move_linear("left", [(0.3, -0.4, 0.3)], speed=0.3, acc=1.0)
    sup.move_linear("left", fling_path, speed=1.4, acc=6.0, profile="fling")
    sup.set_pump(True)        # only with the nozzle in the blow zone; off after max_on_s
    sup.tick()                # call every control cycle: pump on-time, lost controllers
    sup.estop("operator")     # latched: every arm stops, pump off, grippers stop
    sup.reset_estop()         # explicit
    sup.start_heartbeat(2.0)  # a thread kicks every controller's watchdog (``stop_heartbeat``)
    sup.recover()             # after a protective stop: unlock, restart the programs

The controller's safety configuration is the real safety; these are the bridge's soft
guards: per arm a workspace box for the tool tip, checked on the target and on points
sampled every ``limits.path_step`` along the straight segments from where the tool is; the
table floor; the reach from each base; the clearance between tool tips (each sampled point
against where the other tools are); speed and acceleration caps with a separate fling
profile; state older than ``limits.max_state_age`` refuses motion (ur_rtde keeps returning
the last state after the controller disappears); a latched software e-stop; a protective
stop, an emergency stop, a stopped program or a lost controller during a move stops the
other arms and the pump and is raised to the caller; motion is refused while another arm's
position is not known (the clearance cannot be checked); a pump interlock (on only with the
nozzle in the blow zone, never longer than ``pump.max_on_s``, and the blower arm may not
leave the zone while it runs). A refused command raises OutOfLimits naming the limit, the
value and the bound, and nothing is sent. ``dry_run``: every check runs, nothing is sent;
``log`` lists what would have been.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from services.robot_bridge.cell_file import CellFile
from services.robot_bridge.devices import (
    Arm,
    Blower,
    DeviceError,
    EmergencyStop,
    Gripper,
    NotConnected,
    OutOfLimits,
    ProgramStopped,
    ProtectiveStop,
)

PROFILES = ("normal", "fling")


@dataclass(frozen=True)
class Command:
    """What the supervisor sent (or, dry, would have sent)."""

    device: str
    what: str
    args: tuple
    sent: bool


class Supervisor:
    def __init__(
        self,
        cell: CellFile,
        arms: dict[str, Arm],
        grippers: dict[str, Gripper] | None = None,
        blower: Blower | None = None,
        dry_run: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        missing = [a for a in cell.arms if a not in arms]
        if missing:
            raise ValueError(f"arms: {missing} of the cell file have no device")
        self.cell, self.arms = cell, arms
        self.grippers = grippers or {}
        self.blower = blower
        self.dry_run = dry_run
        self.clock = clock
        self.estop_reason: str | None = None
        self.pump_since: float | None = None
        self.log: list[Command] = []
        self.events: list[str] = []
        self._beat: threading.Thread | None = None
        self._beat_stop = threading.Event()
        self.heartbeats = 0
        """Rounds the heartbeat thread has run (each kicks every arm whose program runs)."""
        self.heartbeat_gap = 0.0
        """The longest time between two of its rounds, s (a starved thread shows here)."""
        self.dry_tcp: dict[str, npt.NDArray[np.float64]] = {}
        """Dry run: where each arm's tool would be after the moves so far (the next move is
        checked from there, and the clearance against the others' would-be places)."""

    # ---------------------------------------------------------------- checks
    @property
    def estopped(self) -> bool:
        return self.estop_reason is not None

    def _live(self, name: str):
        """The arm's state, refusing motion on a latched e-stop, a lost or stale controller,
        or a stopped arm."""
        if self.estopped:
            raise EmergencyStop(f"software e-stop latched ({self.estop_reason}): reset_estop() "
                                "after the cell is safe")  # fmt: skip
        st = self.arms[name].state()
        if not st.connected:
            raise NotConnected(f"arm {name}: not connected")
        age = self.clock() - st.received
        if age > self.cell.limits.max_state_age:
            raise NotConnected(f"arm {name}: state is {age:.3f} s old (limit "
                               f"{self.cell.limits.max_state_age} s): the controller may be "
                               "gone")  # fmt: skip
        if st.emergency_stop:
            raise EmergencyStop(f"arm {name}: emergency stop (physical reset needed)")
        if st.protective_stop:
            raise ProtectiveStop(f"arm {name}: protective stop: unlock it on the pendant or "
                                 "the dashboard, then resume")  # fmt: skip
        return st

    def sampled_path(self, start: npt.ArrayLike, path: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Points every path_step m along the straight segments start -> path[0] -> ...,
        the path's points included."""
        pts = [np.asarray(start, np.float64)]
        step = self.cell.limits.path_step
        for p in np.asarray(path, np.float64).reshape(-1, 3):
            a = pts[-1]
            n = max(1, math.ceil(float(np.linalg.norm(p - a)) / step))
            pts += [a + (p - a) * (k / n) for k in range(1, n + 1)]
        return np.asarray(pts[1:])

    def check_move(
        self,
        name: str,
        path: npt.ArrayLike,
        speed: float,
        acc: float,
        profile: str = "normal",
        orientation: npt.ArrayLike | None = None,
    ) -> npt.NDArray[np.float64]:
        """Raise (OutOfLimits, NotConnected, EmergencyStop, ProtectiveStop) unless arm
        ``name`` may move its tool (down, or with its axes ``orientation``) through ``path``:
        every sampled point within the limits, every waypoint within the arm's kinematic
        reach (``Arm.unreachable``); returns the sampled points checked."""
        if name not in self.arms:
            raise OutOfLimits(f"arm = {name!r}: expected one of {list(self.arms)}")
        if profile not in PROFILES:
            raise OutOfLimits(f"profile = {profile!r}: expected one of {list(PROFILES)}")
        pts_in = np.asarray(path, np.float64)
        if pts_in.size == 0 or pts_in.size % 3 or not np.all(np.isfinite(pts_in)):
            raise OutOfLimits(f"arm {name}: path {pts_in.tolist()!r}: expected finite (x, y, z) "
                              "points")  # fmt: skip
        lim, spec = self.cell.limits, self.cell.arms[name]
        v_cap, a_cap = ((lim.fling_tcp_speed, lim.fling_tcp_acc) if profile == "fling"
                        else (lim.max_tcp_speed, lim.max_tcp_acc))  # fmt: skip
        if not 0 < speed <= v_cap:
            raise OutOfLimits(f"arm {name}: speed {speed} m/s: expected in (0, {v_cap}] "
                              f"({profile} profile)")  # fmt: skip
        if not 0 < acc <= a_cap:
            raise OutOfLimits(f"arm {name}: acceleration {acc} m/s^2: expected in (0, {a_cap}] "
                              f"({profile} profile)")  # fmt: skip
        st = self._live(name)
        pts = self.sampled_path(self.tcp(name, st.tcp), pts_in)
        lo, hi = np.asarray(spec.box_min), np.asarray(spec.box_max)
        base = np.asarray(spec.base)
        others = {}
        for o in self.arms:
            if o == name:
                continue
            ost = self.arms[o].state()  # where the others are must be known, not remembered
            if not ost.connected or self.clock() - ost.received > lim.max_state_age:
                raise NotConnected(f"arm {name}: arm {o}'s position is not known (its state is "
                                   "lost or stale): the clearance cannot be checked")  # fmt: skip
            others[o] = self.tcp(o, ost.tcp)
        for p in pts:
            where = f"arm {name}: path point ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f})"
            if p[2] < lim.table_z:
                raise OutOfLimits(f"{where}: below the table floor z = {lim.table_z} m")
            out = np.nonzero((p < lo) | (p > hi))[0]
            if len(out):
                k = int(out[0])
                raise OutOfLimits(f"{where}: outside its workspace box on {'xyz'[k]} "
                                  f"([{lo[k]}, {hi[k]}] m)")  # fmt: skip
            r = float(np.linalg.norm(p - base))
            if not lim.reach_min <= r <= lim.reach_max:
                raise OutOfLimits(f"{where}: {r:.3f} m from its base: expected "
                                  f"{lim.reach_min}-{lim.reach_max} m")  # fmt: skip
            for o, tcp in others.items():
                d = float(np.linalg.norm(p - tcp))
                if d < lim.min_clearance:
                    raise OutOfLimits(f"{where}: {d:.3f} m from arm {o}'s tool: expected at "
                                      f"least {lim.min_clearance} m")  # fmt: skip
        why = self.arms[name].unreachable(pts_in.reshape(-1, 3), orientation)
        if why:
            raise OutOfLimits(why)
        if name == "blower" and self.pump_running():
            z_lo, z_hi = np.asarray(self.cell.pump.zone_min), np.asarray(self.cell.pump.zone_max)
            if np.any((pts < z_lo) | (pts > z_hi)):
                raise OutOfLimits("arm blower: the path leaves the blow zone while the pump "
                                  "runs: switch it off first")  # fmt: skip
        return pts

    def tcp(self, name: str, live: npt.ArrayLike | None = None) -> npt.NDArray[np.float64]:
        """Arm ``name``'s tool tip: where the dry moves left it, else ``live`` (its state)."""
        if name in self.dry_tcp:
            return self.dry_tcp[name]
        return np.asarray(self.arms[name].state().tcp if live is None else live, np.float64)

    # ---------------------------------------------------------------- commands
    def _send(self, device: str, what: str, args: tuple, fn: Callable[[], object]) -> None:
        self.log.append(Command(device, what, args, not self.dry_run))
        if not self.dry_run:
            fn()

    def move_linear(
        self,
        name: str,
        path: npt.ArrayLike,
        speed: float,
        acc: float,
        profile: str = "normal",
        orientation: npt.ArrayLike | None = None,
    ) -> None:
        """Check, then move (the tool down, or with its axes ``orientation`` in the cell
        frame); a protective or emergency stop during the move stops the other arms and the
        pump before it is raised."""
        self.check_move(name, path, speed, acc, profile, orientation)
        self._move(name, path, speed, acc, profile, orientation)

    def _move(self, name, path, speed, acc, profile, orientation) -> None:
        pts = np.asarray(path, np.float64).reshape(-1, 3)
        rot = None if orientation is None else np.asarray(orientation, np.float64)
        if rot is not None and (rot.shape != (3, 3) or not np.allclose(rot @ rot.T, np.eye(3),
                                                                        atol=1e-6)):  # fmt: skip
            raise OutOfLimits(f"arm {name}: orientation {np.asarray(orientation).tolist()}: "
                              "expected a 3 x 3 rotation")  # fmt: skip
        kw = {} if rot is None else {"orientation": rot}
        try:
            self._send(name, "move_linear", (pts.tolist(), speed, acc, profile),
                       lambda: self.arms[name].move_linear(pts, speed, acc, **kw))  # fmt: skip
        except (ProtectiveStop, EmergencyStop, ProgramStopped, NotConnected) as e:
            self._halt(f"arm {name}: {e}")
            raise
        if self.dry_run:
            self.dry_tcp[name] = pts[-1].copy()

    def move_together(
        self,
        paths: dict[str, npt.ArrayLike],
        speed: float,
        acc: float,
        profile: str = "normal",
        orientations: dict[str, npt.ArrayLike] | None = None,
    ) -> None:
        """Move several arms at once (both grippers holding one cloth): every path is checked
        from where its arm is, and the moving arms' paths against each other point by point
        (the i-th sampled points of two paths, which the arms pass at about the same time);
        then they run in parallel (each tool down, or with its axes ``orientations[name]``).
        The first failure halts the others."""
        rots = orientations or {}
        import threading

        sampled = {n: self.check_move(n, p, speed, acc, profile, rots.get(n))
                   for n, p in paths.items()}  # fmt: skip
        names = list(sampled)
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                pa, pb = sampled[a], sampled[b]
                k = np.linspace(0, 1, max(len(pa), len(pb)))
                qa = pa[np.minimum((k * (len(pa) - 1)).round().astype(int), len(pa) - 1)]
                qb = pb[np.minimum((k * (len(pb) - 1)).round().astype(int), len(pb) - 1)]
                d = float(np.linalg.norm(qa - qb, axis=1).min())
                if d < self.cell.limits.min_clearance:
                    lim = self.cell.limits.min_clearance
                    raise OutOfLimits(f"arms {a} and {b}: their paths pass {d:.3f} m apart: "
                                      f"expected at least {lim} m")  # fmt: skip
        if self.dry_run or len(names) == 1:
            for n in names:
                self._move(n, paths[n], speed, acc, profile, rots.get(n))
            return
        errors: list[BaseException] = []

        def run(n: str) -> None:
            try:
                self._move(n, paths[n], speed, acc, profile, rots.get(n))
            except BaseException as e:  # raised below, in the caller's thread
                errors.append(e)
                self._halt(f"arm {n}: {e}")

        threads = [threading.Thread(target=run, args=(n,), daemon=True) for n in names]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        if errors:
            raise errors[0]

    def gripper(self, name: str, what: str) -> None:
        """``what``: close, open or stop (stop is allowed during an e-stop)."""
        if what not in ("close", "open", "stop"):
            raise OutOfLimits(f"gripper command = {what!r}: expected close, open or stop")
        if name not in self.grippers:
            raise OutOfLimits(f"gripper = {name!r}: expected one of {list(self.grippers)}")
        if what != "stop" and self.estopped:
            raise EmergencyStop(f"software e-stop latched ({self.estop_reason})")
        self._send(f"gripper {name}", what, (), getattr(self.grippers[name], what))

    def pump_running(self) -> bool:
        return self.pump_since is not None

    def set_pump(self, on: bool) -> None:
        """On only with the nozzle (the blower arm's tool tip) in the blow zone; off always."""
        if self.blower is None:
            raise OutOfLimits("pump: the cell has no blower device")
        if on:
            st = self._live("blower")
            lo, hi = np.asarray(self.cell.pump.zone_min), np.asarray(self.cell.pump.zone_max)
            tcp = self.tcp("blower", st.tcp)
            if np.any((tcp < lo) | (tcp > hi)):
                raise OutOfLimits(f"pump: the nozzle at ({tcp[0]:.3f}, {tcp[1]:.3f}, "
                                  f"{tcp[2]:.3f}) is outside the blow zone "
                                  f"{list(lo)}-{list(hi)}")  # fmt: skip
        self._send("pump", "set", (bool(on),), lambda: self.blower.set_pump(bool(on)))
        if not on:
            self.pump_since = None
        elif self.pump_since is None:
            self.pump_since = self.clock()

    def tick(self) -> list[str]:
        """One control cycle's watch: each arm's heartbeat (its controller's watchdog), the
        pump's on-time, lost or stale controllers, stopped arms (each stops the pump).
        Returns what happened (also kept in ``events``)."""
        happened = []
        if self.pump_running() and self.clock() - self.pump_since > self.cell.pump.max_on_s:
            self._pump_off()
            happened.append(f"pump: on for more than {self.cell.pump.max_on_s} s; switched off")
        for name, arm in self.arms.items():
            try:
                arm.heartbeat()  # the controller's watchdog: silence stops the arm there too
            except DeviceError as e:
                happened.append(f"arm {name}: heartbeat failed: {e}")
            st = arm.state()
            age = self.clock() - st.received
            bad = ("not connected" if not st.connected
                   else "emergency stop" if st.emergency_stop
                   else "protective stop" if st.protective_stop
                   else f"state {age:.3f} s old" if age > self.cell.limits.max_state_age
                   else None)  # fmt: skip
            if bad and self.pump_running():
                self._pump_off()
                happened.append(f"arm {name}: {bad}; pump switched off")
            elif bad:
                happened.append(f"arm {name}: {bad}")
        self.events += happened
        return happened

    def _pump_off(self) -> None:
        if self.blower is not None:
            try:
                self._send("pump", "set", (False,), lambda: self.blower.set_pump(False))
            except DeviceError as e:
                self.events.append(f"pump: could not switch off: {e}")
        self.pump_since = None

    def halt(self, why: str) -> None:
        """Stop every arm, the pump and the grippers, each tried even if another fails (not
        latched: the software e-stop is ``estop``)."""
        self._halt(why)

    def _halt(self, why: str) -> None:
        """Stop every arm, the pump and the grippers, each tried even if another fails."""
        self.events.append(f"halt: {why}")
        for name, arm in self.arms.items():
            try:
                self._send(name, "stop", (), arm.stop)
            except DeviceError as e:
                self.events.append(f"arm {name}: stop failed: {e}")
        self._pump_off()
        for name, g in self.grippers.items():
            try:
                self._send(f"gripper {name}", "stop", (), g.stop)
            except DeviceError as e:
                self.events.append(f"gripper {name}: stop failed: {e}")

    def start_heartbeat(self, watchdog_hz: float) -> None:
        """Kick every arm's controller watchdog from a thread, four times per watchdog period,
        whatever the bridge is doing (an arm waiting while the others move, the operator's
        prompt): the watchdog then stops an arm only when the bridge itself is gone. An arm
        whose program is stopped (a protective stop) is skipped; a failed kick is kept in
        ``events`` once per distinct failure."""
        if self._beat is not None or watchdog_hz <= 0 or self.dry_run:
            return
        period = 0.25 / watchdog_hz
        self._beat_stop.clear()
        last: dict[str, str] = {}

        def beat() -> None:
            t_last = time.monotonic()
            while not self._beat_stop.wait(period):
                now = time.monotonic()
                self.heartbeat_gap = max(self.heartbeat_gap, now - t_last)
                t_last = now
                for name, arm in self.arms.items():
                    st = arm.state()
                    if not st.connected or not st.program_running or st.protective_stop:
                        continue
                    try:
                        arm.heartbeat()
                        last.pop(name, None)
                    except DeviceError as e:
                        if last.get(name) != str(e):
                            last[name] = str(e)
                            self.events.append(f"arm {name}: heartbeat failed: {e}")
                self.heartbeats += 1

        self._beat = threading.Thread(target=beat, daemon=True, name="supervisor-heartbeat")
        self._beat.start()

    def stop_heartbeat(self) -> None:
        """Stop the heartbeat thread (the watchdogs then stop the arms within their period)."""
        if self._beat is not None:
            self._beat_stop.set()
            self._beat.join(5.0)
            self._beat = None

    def needs_recovery(self) -> dict[str, str]:
        """The arms that cannot move until recovered, and why (a protective stop, an emergency
        stop, a stopped program, a lost controller)."""
        out = {}
        for name, arm in self.arms.items():
            st = arm.state()
            why = ("not connected" if not st.connected
                   else "emergency stop" if st.emergency_stop
                   else "protective stop" if st.protective_stop
                   else "program stopped" if not st.program_running
                   else "")  # fmt: skip
            if why:
                out[name] = why
        return out

    def raise_if_stopped(self, doing: str) -> None:
        """Raise the typed error of the first arm that needs recovery (see needs_recovery)."""
        for name, why in self.needs_recovery().items():
            kind = {"emergency stop": EmergencyStop, "protective stop": ProtectiveStop,
                    "program stopped": ProgramStopped}.get(why, NotConnected)  # fmt: skip
            raise kind(f"arm {name}: {why} while {doing}")

    def recover(self) -> list[str]:
        """Bring back every arm that a protective stop or a stopped program halted: its backend
        unlocks the protective stop (the controller refuses for a few seconds after the stop:
        ProtectiveStop then, try again), closes the popup and restarts its control program.
        An emergency stop is refused (EmergencyStop: a person resets it on the cell), a lost
        controller too (NotConnected); a dry run sends nothing (ProtectiveStop: unlock it on
        the pendant). Returns the arms recovered."""
        todo = self.needs_recovery()
        for name, why in todo.items():
            if why == "emergency stop":
                raise EmergencyStop(f"arm {name}: emergency stop: release it on the cell and "
                                    "power the arm on (pendant), then resume")  # fmt: skip
            if why == "not connected":
                raise NotConnected(f"arm {name}: its controller does not answer: check its "
                                   "cable and power, then restart the bridge")  # fmt: skip
        for name, why in todo.items():
            recover = getattr(self.arms[name], "recover", None)
            if self.dry_run or recover is None:
                raise ProtectiveStop(f"arm {name}: {why}: unlock it and start its program on the "
                                     "pendant (a dry run sends nothing)")  # fmt: skip
            self.log.append(Command(name, "recover", (why,), True))
            recover()
            self.events.append(f"arm {name}: recovered from {why}")
        return list(todo)

    def estop(self, reason: str) -> None:
        """Latch the software e-stop and halt everything; only reset_estop() clears it."""
        self.estop_reason = reason
        self._halt(f"e-stop: {reason}")

    def reset_estop(self) -> None:
        """Clear the latched e-stop (refused while an arm reports a physical emergency stop)."""
        held = [n for n, a in self.arms.items() if a.state().emergency_stop]
        if held:
            raise EmergencyStop(f"arms {held} report an emergency stop: reset it on the cell")
        self.estop_reason = None
