"""A world under the simulated cell: a cloth (or a bag) in our simulator that the simulated
arms grasp, carry and blow at, seen by cameras that render it as it moves, so a bridge
episode on the simulated cell runs closed loop on simulated fabric.

Usage::

    scene = LiveScene({"top": LiveCamera(K, T, (1280, 800), depth=True)}, speedup=4.0)
    with SimulatedCell(folder, [], K, T, cameras=scene.cell_file_cameras(),
                       motion_speedup=4.0) as cell:
        scene.attach(cell)                      # follows the controllers and the grippers
        scene.lay_cloth(0.7, 0.5, seed=3)       # the operator's reset: a crumpled towel
        ...                                     # dextairity bridge run --cell cell.cell_path
    scene.stop()

What it reads is what the world would feel, not what the bridge says: every ~20-50 ms the
three simulated controllers' tool tips and outputs (their own state, ``fault("state")``),
the WSG50's finger width and the RG2's tool output. A gripper that closes (the WSG50 below
``WSG_CLOSED`` mm, the RG2's output on) holds the fabric within ``GRASP_RADIUS`` of its
fingertips (``ClothSim.grasp``) and carries it with its tool tip (in straight lines between
the tips read) until it opens; the pump's
output switches the jet, the nozzle at the blower's tool tip along its tool axis. The
physics advances by the wall-clock time since its last step times ``speedup`` (the arms'
motion speed-up) times ``pace``, at most ``MAX_STEP_S`` of simulated time a step. Where the
physics cannot keep up (a step wanted more than that), it slows the arms: the controllers'
``pace`` (``ur_controller``'s command) drops to what the physics did of what it wanted, and
climbs back by ``PACE_UP`` a step while it keeps up, never below real time (1 / speedup),
so on a busy machine the fabric still follows the arms' motion at its speed, rather than
seeing them jump (a shake would then jerk a bag, not rock it).

Cameras (``LiveCamera``: pinhole intrinsics, camera-to-cell extrinsics, size, depth or not)
render the fabric's mesh (``Cameras.pinhole``) over a textured table (depth: the table plane)
or a backdrop, served by a ``camera.FrameServer``: the cell file's cameras are ``kind =
"simulated"``. The arms are not drawn: the bridge reads its cameras with them out of view.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from services.robot_bridge.simulated.camera import FrameServer
from shared.sim.render import Cameras

WSG_CLOSED = 30.0
"""The WSG50 counts as closed below this finger width, mm (open: 110)."""
GRASP_RADIUS = 0.03
"""The fabric a closing gripper holds: within this of its fingertips, m (the simulator's
grasp radius, ``shared.envs.unfold``)."""
MAX_STEP_S = 0.1
"""At most this much simulated time per physics step, s."""
PACE_UP = 1.05
"""A step that kept up raises the arms' pace by this factor (up to 1)."""
PACE_SEND = 0.05
"""The controllers are told a new pace when it differs from theirs by this fraction."""
TABLE_RGB = (52, 74, 58)
"""The table's colour (a dark green mat, unlike every cloth's colour)."""
BACKDROP_RGB = (20, 62, 26)
"""The backdrop behind held fabric (a dark green screen: a shaded grey bag differs from it by
more than the views' colour threshold)."""


@dataclass(frozen=True)
class LiveCamera:
    intrinsics: tuple[float, float, float, float]
    extrinsics: npt.NDArray[np.float64]
    """Camera to cell, 4 x 4 (OpenCV's axes: z ahead, y down)."""
    size: tuple[int, int]
    """Width, height in pixels."""
    depth: bool = False
    table: bool = True
    """Looks at the table (its background is the table plane) or at the backdrop."""


def _background(cam: LiveCamera, seed: int) -> tuple[np.ndarray, np.ndarray | None]:
    """The camera's view of the empty cell: a textured table (and its depth) or backdrop."""
    w, h = cam.size
    fx, fy, cx, cy = cam.intrinsics
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    ext = np.asarray(cam.extrinsics, np.float64)
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1) @ ext[:3, :3].T
    depth = None
    if cam.table:
        t = np.where(rays[..., 2] < -1e-9, -ext[2, 3] / np.minimum(rays[..., 2], -1e-9), 0.0)
        xy = ext[:2, 3] + t[..., None] * rays[..., :2]
        shade = 1.0 + 0.10 * np.sin(xy[..., 0] * 23) * np.cos(xy[..., 1] * 19)
        rgb = shade[..., None] * np.asarray(TABLE_RGB, np.float64)
        depth = t.astype(np.float32) if cam.depth else None
    else:
        shade = 1.0 + 0.10 * np.sin(u * 0.05) * np.cos(v * 0.04)
        rgb = shade[..., None] * np.asarray(BACKDROP_RGB, np.float64)
    rng = np.random.default_rng(seed)
    rgb = np.clip(rgb + rng.normal(0.0, 1.5, rgb.shape), 0, 255).astype(np.uint8)
    return rgb, depth


class LiveScene:
    def __init__(self, cameras: dict[str, LiveCamera], speedup: float = 1.0) -> None:
        self.cameras = cameras
        self.speedup = float(speedup)
        self._bg = {n: _background(c, k) for k, (n, c) in enumerate(cameras.items())}
        self._render = Cameras()
        self._lock = threading.RLock()
        self.world = None
        """The fabric now: a ``ClothWorld`` or ``BagWorld`` (None: an empty cell)."""
        self.cell = None
        self.server = FrameServer({n: self._frame_of(n) for n in cameras}).start()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.steps = 0
        self.sim_time = 0.0
        self.pace = 1.0
        """The fraction of ``speedup`` the arms move at now (1 where the physics keeps up)."""
        self.paces: deque[tuple[float, float]] = deque(maxlen=100_000)
        """Each pace the controllers were told: (wall-clock time, pace)."""
        self.error = ""
        """Why the physics thread stopped ("" while it runs, or after a clean stop)."""
        self.grasps: list[tuple[str, int]] = []
        """Each gripper closing: which, and how many particles it took."""
        self.pump_on_s = 0.0
        """Simulated seconds the jet has blown."""
        self.truth: dict[str, list[tuple[float, float]]] = {n: [] for n in cameras}
        """Per camera, at every frame served: (wall-clock time, what the simulator itself
        measures of its fabric then: a bag's side area in m^2, a cloth's coverage)."""
        self.centroids: deque[tuple[float, np.ndarray]] = deque(maxlen=100_000)
        """At every physics step with fabric in the cell (the last 100,000): (wall-clock time,
        the fabric's mean particle position in the cell's frame, m)."""

    # ------------------------------------------------------------ the cell file
    def cell_file_cameras(self) -> str:
        """The cell file's [cameras.NAME] sections of this world's cameras."""
        host, port = self.server.address
        out = []
        for n, c in self.cameras.items():
            ext = [[float(v) for v in row] for row in np.asarray(c.extrinsics)]
            k = [float(v) for v in c.intrinsics]
            out.append(f'[cameras.{n}]\nkind = "simulated"\ndevice = "{host}:{port}"\n'
                       f"intrinsics = {k}\nextrinsics = {ext}")  # fmt: skip
        return "\n".join(out)

    # ------------------------------------------------------------ the world
    def attach(self, cell) -> LiveScene:
        """Follow ``cell``'s (a ``SimulatedCell``) controllers and grippers from now on."""
        from services.robot_bridge.cell_file import load_cell_file

        self.cell = cell
        self._spec = load_cell_file(cell.cell_path)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def lay_cloth(self, width: float, height: float, seed: int, crumpled: bool = True,
                  resolution: int = 32) -> None:  # fmt: skip
        """The operator's reset: a ``width`` x ``height`` m cloth on the table, crumpled as the
        simulator crumples (seeded)."""
        world = ClothWorld.lay(width, height, seed, crumpled, resolution)
        with self._lock:
            self.world = world

    def hang_bag(self, bag: str, seed: int, origin) -> None:
        """The operator's reset of a bag cell: the closed bag hung between the grippers where
        they are now (their tool tips are its mouth corners)."""
        tips = [self.cell.tool("left"), self.cell.tool("right")]
        world = BagWorld.hang(bag, seed, np.asarray(origin, np.float64), tips)
        with self._lock:
            self.world = world

    def clear(self) -> None:
        with self._lock:
            self.world = None

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
        self.server.stop()

    # ------------------------------------------------------------ following the devices
    def _run(self) -> None:
        try:
            self._follow()
        except BaseException as e:  # kept and said: a frozen world must not look like a bug
            self.error = f"{type(e).__name__}: {e}"
            import sys
            import traceback

            print(f"LiveScene: the physics thread stopped: {self.error}", file=sys.stderr)
            traceback.print_exc()

    def _follow(self) -> None:
        last = time.monotonic()
        held = [False, False]
        floor = min(1.0, 1.0 / self.speedup)
        while not self._stop.is_set():
            try:
                states = {n: c.fault("state") for n, c in self.cell.controllers.items()}
            except (RuntimeError, ValueError, OSError):
                return  # the cell stopped
            tips = {n: self.cell.tool(n, st) for n, st in states.items()}
            closed = [self.cell.wsg.width < WSG_CLOSED,
                      bool(states["right"]["digital_output_bits"] >> 16 & 1)]  # fmt: skip
            pump = bool(states["blower"]["digital_output_bits"] >> self._spec.pump.output & 1)
            now = time.monotonic()
            theirs = [st["pace"] for st in states.values()]
            want = (now - last) * self.speedup * min(theirs)  # the arms' time since the last step
            dt = min(MAX_STEP_S, want)
            last = now
            with self._lock:
                w = self.world
                if w is not None:
                    targets = {}
                    for g, arm in enumerate(("left", "right")):
                        if closed[g] and not held[g]:
                            self.grasps.append((arm, w.grasp(g, tips[arm][0])))
                        elif not closed[g] and held[g]:
                            w.release(g)
                        if closed[g]:
                            targets[g] = tips[arm][0]
                    w.blower(pump, *tips["blower"])
                    w.advance(dt, targets)
                    self.centroids.append((time.monotonic(), w.meshes()[0][0].mean(axis=0)))
                    self.pump_on_s += dt if pump else 0.0
                held = closed
                self.sim_time += dt
                self.steps += 1
            if w is None:
                pace = 1.0  # an empty cell: nothing to keep up with
            elif want > dt:
                pace = max(floor, self.pace * dt / want)
            else:
                pace = min(1.0, self.pace * PACE_UP)
            self._set_pace(pace, theirs)
            time.sleep(0.005)

    def _set_pace(self, pace: float, theirs: list[float]) -> None:
        """Keep ``pace`` and tell the controllers where theirs differs from it by PACE_SEND."""
        self.pace = pace
        if all(abs(t - pace) <= PACE_SEND * pace for t in theirs):
            return
        try:
            for c in self.cell.controllers.values():
                c.fault(f"pace {pace:.4f}")
        except (RuntimeError, ValueError, OSError):
            return  # the cell stopped: the next state read ends the thread
        self.paces.append((time.monotonic(), pace))

    # ------------------------------------------------------------ cameras
    def _frame_of(self, name: str):
        def frame():
            cam = self.cameras[name]
            rgb, depth = self._bg[name]
            rgb = rgb.copy()
            depth = None if depth is None else depth.copy()
            with self._lock:
                meshes = [] if self.world is None else self.world.meshes()
                measure = None if self.world is None else self.world.measure()
            if measure is not None:
                self.truth[name].append((time.monotonic(), measure))
            for x, tri, color in meshes:
                v = self._render.pinhole(x, tri, color, cam.intrinsics, cam.extrinsics, cam.size)
                rgb[v.mask] = v.rgb[v.mask]
                if depth is not None:
                    depth[v.mask] = np.minimum(depth[v.mask], v.depth[v.mask])
            return rgb, depth

        return frame


def _jet_angles(rot: np.ndarray) -> tuple[float, float]:
    """(yaw, pitch) of a nozzle whose jet is its tool's z axis (``ClothSim.set_blower``)."""
    d = rot[:, 2]
    return math.atan2(-d[0], d[1]), math.asin(max(-1.0, min(1.0, float(d[2]))))


class ClothWorld:
    """One cloth in ``ClothSim``, in the cell frame (the simulator's is the cell's)."""

    def __init__(self, sim, color, flat_area: float) -> None:
        self.sim, self.color, self.flat_area = sim, color, float(flat_area)
        self._cams = Cameras()

    @staticmethod
    def lay(width: float, height: float, seed: int, crumpled: bool, resolution: int):
        from shared.sim.assets import rectangle
        from shared.sim.cloth import ClothSim
        from shared.sim.config import AirConfig, SimConfig
        from shared.sim.crumple import crumple

        asset = rectangle(width, height, resolution=resolution, color=(200, 60, 60))
        sim = ClothSim([asset], SimConfig(), AirConfig(), [int(seed)])
        if crumpled:
            crumple(sim, [int(seed)])
        return ClothWorld(sim, asset.color, width * height)

    def grasp(self, g: int, tip: np.ndarray) -> int:
        return self.sim.grasp(0, g, tip, radius=GRASP_RADIUS)

    def release(self, g: int) -> None:
        self.sim.release(0, g)

    def blower(self, on: bool, tip: np.ndarray, rot: np.ndarray) -> None:
        yaw, pitch = _jet_angles(rot)
        self.sim.set_blower(0, on=on, position=tip, yaw=yaw, pitch=pitch, snap=True)

    def advance(self, seconds: float, targets: dict[int, np.ndarray]) -> None:
        """``seconds`` of physics, the holding grippers moving in straight lines to their
        ``targets`` over them (not in one frame: a jump would fling the fabric)."""
        frames = int(round(seconds / self.sim.config.dt))
        held = {g: t for g, t in targets.items() if self.sim.holding(0, g)}
        if frames > 0 and held:
            self.sim.move_grippers_linear(0, held, frames)
        elif frames > 0:
            self.sim.step(frames)

    def meshes(self):
        """A copy (the kernels change the simulator's arrays in place as it steps)."""
        return [(self.sim.positions(0).copy(), self.sim.triangles(0), self.color)]

    def measure(self) -> float:
        """The cloth's coverage as the simulator measures it (its own top view)."""
        from shared.sim.coverage import coverage_from_mask

        cams = self._cams
        mask = cams.table(self.sim.positions(0), self.sim.triangles(0))
        return coverage_from_mask(mask, cams.table_cell**2, self.flat_area)


class BagWorld:
    """A bag (``shared.sim.bag.BagScene``) hung between the grippers; its frame's origin at
    the cell file's ``[bag] origin``."""

    def __init__(self, scene, origin: np.ndarray) -> None:
        self.scene, self.origin = scene, origin
        xs = [float(scene.sim.gripper_position(0, g)[0]) for g in range(2)]
        self._g = [int(np.argmin(xs)), int(np.argmax(xs))]
        """The bag's gripper held by the left (x < 0) and the right arm."""

    @staticmethod
    def hang(bag: str, seed: int, origin: np.ndarray, tips) -> BagWorld:
        from shared.sim.bag import BagScene, GraspPose, bag_spec

        (left, rot), (right, _) = tips
        mid = 0.5 * (left + right) - origin
        tilt = math.atan2(-rot[2, 1], rot[1, 1])  # the tool's y axis, (0, cos, -sin)
        pose = GraspPose(y=float(mid[1]), z=float(mid[2]),
                         spacing=float(np.linalg.norm(right - left)), tilt=tilt)  # fmt: skip
        return BagWorld(BagScene(bag_spec(bag), seed=int(seed), pose=pose), origin)

    def grasp(self, g: int, tip: np.ndarray) -> int:
        return self.scene.sim.holding(0, self._g[g])  # hung with both corners pinched already

    def release(self, g: int) -> None:
        self.scene.sim.release(0, self._g[g])

    def blower(self, on: bool, tip: np.ndarray, rot: np.ndarray) -> None:
        _yaw, pitch = _jet_angles(rot)
        p = tip - self.origin
        self.scene.sim.set_blower(0, on=on, position=(float(p[0]), float(p[1]), float(p[2])),
                                  yaw=0.0, pitch=pitch, snap=True)  # fmt: skip

    def advance(self, seconds: float, targets: dict[int, np.ndarray]) -> None:
        """As ``ClothWorld.advance``, a frame at a time (the bag's air acts every frame)."""
        sim = self.scene.sim
        frames = int(round(seconds / sim.config.dt))
        held = {self._g[g]: t - self.origin for g, t in targets.items()
                if sim.holding(0, self._g[g])}  # fmt: skip
        start = {g: sim.gripper_position(0, g) for g in held}
        for f in range(1, frames + 1):
            for g, t in held.items():
                sim.move_gripper(0, g, start[g] + (t - start[g]) * (f / frames))
            self.scene.step(1)

    def meshes(self):
        sim = self.scene.sim
        return [(sim.positions(0) + self.origin, sim.triangles(0), self.scene.spec.color)]

    def measure(self) -> float:
        """The bag's side area as the simulator measures it (its own side view), m^2."""
        return self.scene.side_area()
