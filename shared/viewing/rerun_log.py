"""What dextairity shows in Rerun, logged the same way live and from MCAP files.

Usage::

    rec = rr.RecordingStream(APP, recording_id="r1")
    log = RunLogger(rec)
    log.view("actor-0", step_view)             # a StepView (shared.schema.messages.decode_view)
    log.episode("actor-0", episode_end, stored=17)
    log.metrics(learner_metrics)               # a LearnerMetrics
    rec.send_blueprint(blueprint(["actor-0"]))

Entities, per source (actor, robot bridge, or eval method) ``/<source>/...``:

- ``top``: the top-down camera before each primitive (JPEG as recorded), with ``top/action``
  (the grasp line and its two points, a fling's, or pick-and-place's drag) and ``top/blower``
  (the nozzle and its jet direction as an arrow).
- ``value``: a learned choice's value map (the chosen rotation's) as a heatmap over the image,
  with the same overlays and the chosen pixel's predicted coverage.
- ``candidates``: a learned blow's sampled candidates in its action space (p_x right, r_z down,
  scaled to +-100), coloured by score (dark: low, yellow: high), the chosen one large.
- ``choice``: what was chosen and why (text); ``info``: the episode's method, task, seed,
  weights version, coverage and why it ended.
- a bag cell's ``side`` (the side camera after a blow or shake) and ``bag/area`` against
  ``bag/threshold`` (the side area at every frame of each measurement, m^2, also on the
  ``bag_frame`` timeline); its coverage is the measured area over the threshold.
- ``coverage/step`` and ``coverage/blow``: coverage after each interaction step and each blow;
  ``chosen/<kind>/predicted`` and ``chosen/<kind>/obtained``: predicted vs obtained coverage.

Across the run: ``training/coverage/*`` (per stored episode), ``learner/loss/<net>``,
``learner/eps/<net>``, ``learner/replay/<net>``, ``learner/throughput/*``,
``learner/version/*``, ``learner/alive/<actor>``.

Timelines: ``wall_time`` (the default: every entity has it), ``episode`` (the source's episode
number), ``step`` (STEP_STRIDE x episode +
interaction step; the start coverage sits at + 0 and the coverage after step i at + i + 1),
``blow`` (BLOW_STRIDE x step tick + blow step + 1; the grasp at + 0), ``stored`` (the learner's
stored-episode count: training progress) and ``wall_time``.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt
import rerun as rr
import rerun.blueprint as rrb

from shared.schema import dextairity_pb2 as pb
from shared.viewing.views import view_arrays

APP = "dextairity"
STEP_STRIDE = 8
"""Step-timeline ticks per episode (more than MAX_STEPS + 1)."""
BLOW_STRIDE = 8
"""Blow-timeline ticks per step tick (more than NUM_BLOWS + 1)."""
CANDIDATE_SCALE = 100.0
ACTION_COLOR = (255, 64, 64)
BLOWER_COLOR = (64, 160, 255)
BAG_FRAMES = 256
"""``bag_frame``-timeline ticks per blow tick (more than a measurement's frames)."""
FRAME_NS = 50_000_000
"""A bag measurement's frame interval (20 fps), ns."""


def step_tick(episode: int, step: int) -> int:
    return STEP_STRIDE * int(episode) + int(step)


def blow_tick(episode: int, step: int, blow: int) -> int:
    return BLOW_STRIDE * step_tick(episode, step) + int(blow) + 1


def heatmap(values: npt.NDArray[np.float32], under: npt.NDArray[np.uint8]) -> npt.NDArray:
    """A value map (any size) coloured (viridis, its own range) over a grey ``under`` image."""
    h, w = under.shape[:2]
    v = cv2.resize(values, (w, h), interpolation=cv2.INTER_NEAREST)
    lo, hi = float(v.min()), float(v.max())
    q = np.zeros(v.shape, np.uint8) if hi <= lo else ((v - lo) / (hi - lo) * 255).astype(np.uint8)
    colour = cv2.applyColorMap(q, cv2.COLORMAP_VIRIDIS)[..., ::-1]
    grey = cv2.cvtColor(under, cv2.COLOR_RGB2GRAY)[..., None]
    return (0.75 * colour + 0.25 * grey).astype(np.uint8)


def _fmt(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{x:.3f}"


class RunLogger:
    """Logs views, episode ends and learner metrics of one run into ``rec``."""

    def __init__(self, rec: rr.RecordingStream) -> None:
        self.rec = rec
        self._styled: set = set()
        self._alive: set[str] = set()
        self._finals: list[float] = []
        self._times: dict[tuple[str, int], dict[tuple[int, int], int]] = {}

    # ---------------------------------------------------------------- time
    def _time(self, **ticks: int | None) -> None:
        self.rec.reset_time()
        for name, value in ticks.items():
            if value is None:
                continue
            if name == "wall_time":
                self.rec.set_time(name, timestamp=np.datetime64(int(value), "ns"))
            else:
                self.rec.set_time(name, sequence=int(value))

    def _style(self, source: str) -> None:
        if source in self._styled:
            return
        self._styled.add(source)
        log = self.rec.log
        s = CANDIDATE_SCALE
        log(
            f"{source}/candidates/frame",
            rr.Boxes2D(mins=[-s, -s], sizes=[2 * s, 2 * s]),
            static=True,
        )
        log(
            f"{source}/candidates/axes",
            rr.Points2D(
                [[s, 0], [0, s]], labels=["p_x +0.1 m", "r_z +30 deg"], radii=0.5, show_labels=True
            ),
            static=True,
        )
        for path, colour, name in (
            ("coverage/step", (40, 180, 80), "after each step"),
            ("coverage/blow", (64, 160, 255), "after each blow"),
        ):
            log(f"{source}/{path}", rr.SeriesLines(colors=colour, names=name), static=True)

    def _style_kind(self, source: str, kind: str) -> None:
        if (source, kind) in self._styled:
            return
        self._styled.add((source, kind))
        log = self.rec.log
        log(
            f"{source}/chosen/{kind}/predicted",
            rr.SeriesPoints(colors=(255, 170, 0), names=f"{kind} predicted", marker_sizes=4),
            static=True,
        )
        log(
            f"{source}/chosen/{kind}/obtained",
            rr.SeriesPoints(colors=(40, 180, 80), names=f"{kind} obtained", marker_sizes=4),
            static=True,
        )

    # ---------------------------------------------------------------- per step
    def view(self, source: str, v: pb.StepView, stored: int | None = None) -> None:
        self._style(source)
        self._style_kind(source, v.kind)
        if v.blow < 0:
            step, blow = step_tick(v.episode, v.step), blow_tick(v.episode, v.step, -1)
        else:
            step, blow = step_tick(v.episode, v.step), blow_tick(v.episode, v.step, v.blow)
        self._time(
            episode=v.episode, step=step, blow=blow, stored=stored, wall_time=v.header.time_ns
        )
        self._times.setdefault((source, v.episode), {})[v.step, v.blow] = v.header.time_ns
        log, root = self.rec.log, source
        # (the camera is logged as the JPEG it is; it is decoded only to lie under a heatmap)
        rgb, values = view_arrays(v) if v.value_map.data else (None, None)
        log(f"{root}/top", rr.EncodedImage(contents=v.image.data, media_type="image/jpeg"))
        self._overlays(f"{root}/top", v)
        # A blow keeps its step's grasp map in view; a new grasp, fling or pick replaces it.
        if values is not None:
            log(f"{root}/value", rr.Image(heatmap(values, rgb)))
            self._overlays(f"{root}/value", v)
        elif v.kind != "blow":
            log(f"{root}/value", rr.Clear(recursive=True))
        self._candidates(root, v)
        if math.isfinite(v.predicted):
            log(f"{root}/chosen/{v.kind}/predicted", rr.Scalars(v.predicted))
        log(f"{root}/chosen/{v.kind}/obtained", rr.Scalars(v.coverage_after))
        if v.kind in ("bag-blow", "shake"):
            self._bag(root, v)
            return
        what = v.kind if v.blow < 0 else f"blow {v.blow + 1}"
        text = [
            f"**{what}** of step {v.step + 1}, episode {v.episode} ({v.policy}, weights "
            f"v{v.weights_version})",
            f"- coverage before {v.coverage_before:.3f}, after {v.coverage_after:.3f}",
            f"- predicted {_fmt(v.predicted)}",
        ]
        if v.kind == "blow":
            text.append(
                f"- blow p_x {v.blow_action[0] * 0.1:+.3f} m, r_z {v.blow_action[1] * 30:+.1f} deg"
            )
            if v.scores:
                text.append(
                    f"- {len(v.scores)} candidates scored {min(v.scores):.3f} .. "
                    f"{max(v.scores):.3f}"
                )
        else:
            text.append(
                f"- pixel ({v.pixel[0]:.0f}, {v.pixel[1]:.0f}), angle "
                f"{math.degrees(v.angle):.0f} deg"
            )
        log(f"{root}/choice", rr.TextDocument("\n".join(text), media_type=rr.MediaType.MARKDOWN))

    def _bag(self, root: str, v: pb.StepView) -> None:
        """A bag blow or shake: the side camera after it, its area at every frame of the
        measurement against the open threshold (m^2; each frame at the view's wall time minus
        1/20 s per frame still to come: the simulator runs at its own pace), the choice."""
        log = self.rec.log
        if v.side.data:
            log(f"{root}/side", rr.EncodedImage(contents=v.side.data, media_type="image/jpeg"))
        t0, n = v.header.time_ns, len(v.areas)
        for k, a in enumerate(v.areas):
            self._time(episode=v.episode, wall_time=t0 - (n - 1 - k) * FRAME_NS,
                       bag_frame=BAG_FRAMES * blow_tick(v.episode, v.step, v.blow) + k)  # fmt: skip
            log(f"{root}/bag/area", rr.Scalars(a))
            log(f"{root}/bag/threshold", rr.Scalars(v.threshold))
        opened = v.coverage_after >= 1.0
        text = [f"**{v.kind} {v.blow + 1}**, episode {v.episode} ({v.policy}, weights "
                f"v{v.weights_version})",
                f"- side area {v.coverage_after * v.threshold * 1e4:.0f} cm^2 of the threshold "
                f"{v.threshold * 1e4:.0f}: **{'open' if opened else 'not open'}** "
                f"({v.coverage_after:.2f})"]  # fmt: skip
        if v.kind == "bag-blow":
            from shared.sim.bag import BLOW_BOX

            a = [lo + (x + 1) * 0.5 * (hi - lo) for x, (lo, hi) in zip(v.blow_action, BLOW_BOX,
                                                                        strict=True)]  # fmt: skip
            text.append(f"- nozzle p_y {a[0]:+.3f} m, p_z {a[1]:.3f} m, r_x "
                        f"{math.degrees(a[2]):+.0f} deg")  # fmt: skip
            if math.isfinite(v.predicted):
                text.append(f"- predicted P(open) {v.predicted:.2f}")
            if v.scores:
                text.append(f"- {len(v.scores)} candidates scored {min(v.scores):.2f} .. "
                            f"{max(v.scores):.2f} (logits)")  # fmt: skip
        log(f"{root}/choice", rr.TextDocument("\n".join(text), media_type=rr.MediaType.MARKDOWN))

    def _overlays(self, base: str, v: pb.StepView) -> None:
        log = self.rec.log
        if v.points:
            p = np.asarray(v.points, np.float32).reshape(2, 2)
            if v.kind == "pick":
                log(
                    f"{base}/action",
                    rr.Arrows2D(origins=p[:1], vectors=p[1:] - p[:1], colors=ACTION_COLOR),
                )
            else:
                log(f"{base}/action", rr.LineStrips2D([p], colors=ACTION_COLOR, radii=1.5))
            log(f"{base}/points", rr.Points2D(p, colors=ACTION_COLOR, radii=4))
        elif v.pixel:
            u, w = v.pixel
            d = 20.0 * np.array([math.cos(v.angle), math.sin(v.angle)])
            line = np.array([[u, w] - d, [u, w] + d], np.float32)
            log(f"{base}/action", rr.LineStrips2D([line], colors=ACTION_COLOR, radii=1.5))
            log(f"{base}/points", rr.Points2D([[u, w]], colors=ACTION_COLOR, radii=4))
        else:
            log(f"{base}/action", rr.Clear(recursive=False))
            log(f"{base}/points", rr.Clear(recursive=False))
        if v.blower:
            b = np.asarray(v.blower, np.float32).reshape(2, 2)
            log(
                f"{base}/blower",
                rr.Arrows2D(origins=b[:1], vectors=b[1:] - b[:1], colors=BLOWER_COLOR, radii=2),
            )
        else:
            log(f"{base}/blower", rr.Clear(recursive=False))
        if v.pixel and math.isfinite(v.predicted):
            log(
                f"{base}/predicted",
                rr.Points2D(
                    [v.pixel],
                    labels=[f"predicted {v.predicted:.3f} / obtained {v.coverage_after:.3f}"],
                    radii=0.1,
                    show_labels=True,
                ),
            )
        else:
            log(f"{base}/predicted", rr.Clear(recursive=False))

    def _candidates(self, root: str, v: pb.StepView) -> None:
        log = self.rec.log
        if v.kind not in ("blow", "bag-blow"):
            log(f"{root}/candidates/all", rr.Clear(recursive=False))
            log(f"{root}/candidates/chosen", rr.Clear(recursive=False))
            return
        s = CANDIDATE_SCALE
        # A bag blow's candidates at (p_y, p_z) (up is higher), their r_x in the labels.
        per, flip = (3, np.array([1.0, -1.0], np.float32)) if v.kind == "bag-blow" else (2, 1.0)
        if v.kind == "bag-blow" and (root, "bag-axes") not in self._styled:
            self._styled.add((root, "bag-axes"))
            log(f"{root}/candidates/axes", rr.Points2D(
                [[s, 0], [0, -s]], labels=["p_y: toward the mouth", "p_z: higher"], radii=0.5,
                show_labels=True), static=True)  # fmt: skip
        if v.scores:
            c = np.asarray(v.candidates, np.float32).reshape(-1, per)[:, :2] * s * flip
            sc = np.asarray(v.scores, np.float32)
            lo, hi = float(sc.min()), float(sc.max())
            q = np.zeros(len(sc), np.uint8) if hi <= lo else ((sc - lo) / (hi - lo) * 255)
            colours = cv2.applyColorMap(q.astype(np.uint8)[:, None], cv2.COLORMAP_VIRIDIS)
            log(
                f"{root}/candidates/all",
                rr.Points2D(
                    c, colors=colours[:, 0, ::-1], radii=3, labels=[f"{x:.3f}" for x in sc]
                ),
            )
        else:
            log(f"{root}/candidates/all", rr.Clear(recursive=False))
        a = np.asarray(v.blow_action, np.float32)[:2] * s * flip
        label = f"{v.policy}: predicted {_fmt(v.predicted)}, obtained {v.coverage_after:.3f}"
        log(
            f"{root}/candidates/chosen",
            rr.Points2D([a], colors=ACTION_COLOR, radii=7, labels=[label], show_labels=True),
        )

    # ---------------------------------------------------------------- per episode
    def episode(
        self, source: str, end: pb.EpisodeEnd, stored: int | None = None, version: int = -1
    ) -> None:
        self._style(source)
        e, log = end.episode, self.rec.log
        # Each coverage at the wall time of the view it follows (views are made as a step
        # ends), else at the episode's end.
        times = self._times.pop((source, e), {})
        t_end = end.header.time_ns
        first = min(times.values()) if times else t_end
        for j, c in enumerate(end.coverage):
            t = first if j == 0 else times.get((j - 1, -1), t_end)
            self._time(episode=e, step=step_tick(e, j), stored=stored, wall_time=t)
            log(f"{source}/coverage/step", rr.Scalars(c))
        per = len(end.blow_coverage) // max(1, len(end.coverage) - 1) if end.blow_coverage else 0
        for k, c in enumerate(end.blow_coverage):
            i, b = divmod(k, per)
            self._time(
                episode=e,
                step=step_tick(e, i),
                blow=blow_tick(e, i, b),
                stored=stored,
                wall_time=times.get((i, b), t_end),
            )
            log(f"{source}/coverage/blow", rr.Scalars(c))
        self._time(
            episode=e,
            step=step_tick(e, 0),
            blow=blow_tick(e, 0, -1),
            stored=stored,
            wall_time=first,
        )
        cov = list(end.coverage) or [math.nan]
        text = [
            f"### {source} episode {e}",
            f"- method **{end.method}**, task **{end.task}**, seed {end.seed}",
            f"- weights version {version if version >= 0 else '-'}",
            f"- coverage {cov[0]:.3f} -> {cov[-1]:.3f} in {len(cov) - 1} steps",
            f"- ended: {end.ended or 'after the last step'}"
            + ("" if end.complete else " (INCOMPLETE: the source stopped)"),
            f"- {end.cpu_s:.1f} CPU-s, {end.robot_s:.1f} robot-s, {end.transitions} transitions",
        ]
        log(f"{source}/info", rr.TextDocument("\n".join(text), media_type=rr.MediaType.MARKDOWN))
        if stored is not None and end.complete and end.coverage:
            self._finals = (self._finals + [end.coverage[-1]])[-32:]
            self._time(stored=stored, wall_time=end.header.time_ns)
            log("training/coverage/final", rr.Scalars(end.coverage[-1]))
            log("training/coverage/start", rr.Scalars(end.coverage[0]))
            log("training/coverage/mean32", rr.Scalars(float(np.mean(self._finals))))

    # ---------------------------------------------------------------- per run
    def metrics(self, m: pb.LearnerMetrics, service: bool = True) -> None:
        """One report of the learner; ``service``: from the distributed learner (which also
        reports throughput, policy lag and actors; the in-process trainer does not)."""
        self._time(stored=m.episodes, wall_time=m.header.time_ns or None)
        log = self.rec.log
        for n, v in m.losses.items():
            log(f"learner/loss/{n}", rr.Scalars(v))
        for n, v in m.val_losses.items():  # the held-out validation samples'
            log(f"learner/loss/{n}_validation", rr.Scalars(v))
        for n, v in m.eps.items():
            log(f"learner/eps/{n}", rr.Scalars(v))
        for n, v in m.replay_sizes.items():
            log(f"learner/replay/{n}", rr.Scalars(float(v)))
        log("learner/version/weights", rr.Scalars(float(m.weights_version)))
        if not service:
            return
        log("learner/throughput/transitions_per_s", rr.Scalars(m.transitions_per_s))
        log("learner/throughput/policy_lag", rr.Scalars(m.policy_lag))
        log("learner/version/actors", rr.Scalars(float(m.actors)))
        now = set(m.actor_ids)
        for a in sorted(now | self._alive):
            log(f"learner/alive/{a}", rr.Scalars(1.0 if a in now else 0.0))
        self._alive |= now


def _plot(name: str, origin: str) -> rrb.TimeSeriesView:
    """A plot that shows all of its data, whatever the time cursor (not a window around it)."""
    whole = rr.TimeRange(start=rr.TimeRangeBoundary.infinite(), end=rr.TimeRangeBoundary.infinite())
    return rrb.TimeSeriesView(name=name, origin=origin, axis_x=rrb.TimeAxis(view_range=whole))


def _tab(s: str, bag: bool) -> rrb.Vertical:
    if bag:  # a bag cell: the side camera and its area against the threshold
        top = (
            rrb.Spatial2DView(name="top camera (before the blow)", origin=f"/{s}/top"),
            rrb.Spatial2DView(name="side camera (after it)", origin=f"/{s}/side"),
            rrb.Spatial2DView(name="blow candidates (p_y, p_z)", origin=f"/{s}/candidates"),
        )
        bottom = (_plot(name="side area vs threshold (m^2)", origin=f"/{s}/bag"),
                  _plot(name="area / threshold", origin=f"/{s}/coverage"))  # fmt: skip
    else:
        top = (
            rrb.Spatial2DView(name="camera (before the action)", origin=f"/{s}/top"),
            rrb.Spatial2DView(name="value map of the choice", origin=f"/{s}/value"),
            rrb.Spatial2DView(name="blow candidates (p_x, r_z)", origin=f"/{s}/candidates"),
        )
        bottom = (_plot(name="coverage", origin=f"/{s}/coverage"),
                  _plot(name="predicted vs obtained", origin=f"/{s}/chosen"))  # fmt: skip
    return rrb.Vertical(
        rrb.Horizontal(*top, rrb.TextDocumentView(name="choice", origin=f"/{s}/choice"),
                       column_shares=[3, 3, 3, 2]),
        rrb.Horizontal(*bottom, rrb.TextDocumentView(name="episode", origin=f"/{s}/info"),
                       column_shares=[2, 2, 1]),
        row_shares=[3, 2],
        name=s,
    )  # fmt: skip


def blueprint(
    sources: list[str],
    timeline: str = "wall_time",
    training: bool = True,
    service: bool = True,
    bags: bool = False,
) -> rrb.Blueprint:
    """Per source a tab: camera, value map, blow candidates and the choice side by side, the
    coverage plots and episode facts below (``bags``: a bag cell's tab, with the side camera
    and its area against the open threshold); the run's training plots along the bottom
    (unless not ``training``, e.g. an evaluation; without the distributed learner's
    throughput and actor plots unless ``service``)."""
    tabs = [_tab(s, bags) for s in sources]
    views = [
        _plot(name="coverage over training", origin="/training/coverage"),
        _plot(name="losses", origin="/learner/loss"),
        _plot(name="eps", origin="/learner/eps"),
        _plot(name="replay sizes", origin="/learner/replay"),
    ]
    if service:
        views += [
            _plot(name="throughput and lag", origin="/learner/throughput"),
            _plot(name="weights version and actors", origin="/learner/version"),
            _plot(name="actors alive", origin="/learner/alive"),
        ]
    else:
        views.append(_plot(name="weights version", origin="/learner/version"))
    plots = rrb.Horizontal(*views)
    if not tabs:
        root = plots
    elif training:
        root = rrb.Vertical(rrb.Tabs(*tabs), plots, row_shares=[3, 1])
    else:
        root = rrb.Tabs(*tabs)
    return rrb.Blueprint(
        root,
        rrb.TimePanel(timeline=timeline, state="collapsed"),
        rrb.SelectionPanel(expanded=False),
        rrb.BlueprintPanel(expanded=False),
    )
