"""Encoding, validation and decoding of every message (defined in ``dextairity.proto``).

Usage::

    h = Headers(run_id="r1", source_id="actor-0")          # numbers seq, stamps time
    payload = encode_transition(h.next(), sample, episode=3, step=1, weights_version=12)
    header, sample, meta = decode_transition(payload)       # ValueError naming the field
    payload = encode_weights(h.next(), version, blobs, method="dextairity", stage="both")

A decoder checks the size first, then the schema version (a message of another version is
refused with both versions), then every field's shape and range, and raises ValueError naming
the field, the value and what was expected.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from shared.schema import dextairity_pb2 as pb
from shared.validation import check_id

SCHEMA_VERSION = 2
"""2: Weights carry their networks' architecture (NetArch); metrics count quarantined files
and name every source's role."""
NETS = ("grasp", "blow", "fling", "pick", "bag")
BAG_ACTIONS = 3
"""A bag blow's (p_y, p_z, r_x)."""
MAX_HEIGHT = 3.0
"""m: a bag transition's heights above the table are within [0, MAX_HEIGHT]."""
MAX_TRANSITION_BYTES = 4 << 20
"""A transition carries one image of at most 512 x 512 x 3 (0.75 MiB); 4 MiB is generous."""
MAX_WEIGHTS_BYTES = 256 << 20
MAX_SMALL_BYTES = 1 << 20
"""Episode ends, acks, metrics."""


@dataclass(frozen=True)
class Sample:
    """One labelled transition for the replay of network ``net`` (fields as the replay stores
    them: ``image`` (S, S, 3) uint8, ``target``, and ``k``/``u``/``v``/``s`` or ``a``)."""

    net: str
    fields: dict[str, Any]


@dataclass
class Headers:
    """Makes the headers of one source: schema version, ids, gap-free seq, time."""

    run_id: str
    source_id: str
    seq: int = 0

    def __post_init__(self) -> None:
        check_id("run_id", self.run_id)
        check_id("source_id", self.source_id)

    def next(self) -> pb.Header:
        h = pb.Header(
            schema_version=SCHEMA_VERSION,
            run_id=self.run_id,
            source_id=self.source_id,
            seq=self.seq,
            time_ns=time.time_ns(),
        )
        self.seq += 1
        return h


# ------------------------------------------------------------------------------ checks
def _parse(cls, payload: bytes, limit: int, what: str):
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise ValueError(f"{what} payload is {type(payload).__name__}: expected bytes")
    n = len(payload)
    if n > limit:
        raise ValueError(f"{what} payload = {n} bytes: expected at most {limit} (oversize)")
    msg = cls()
    try:
        msg.ParseFromString(bytes(payload))
    except Exception as e:  # protobuf raises DecodeError and others for garbage
        raise ValueError(f"{what} payload is malformed ({n} bytes): {e}") from None
    _check_header(msg.header, what)
    return msg


def _check_header(h: pb.Header, what: str) -> None:
    if h.schema_version != SCHEMA_VERSION:
        raise ValueError(
            f"{what} header.schema_version = {h.schema_version}: this program speaks schema "
            f"version {SCHEMA_VERSION}"
        )
    check_id(f"{what} header.run_id", h.run_id)
    check_id(f"{what} header.source_id", h.source_id)


def _check_unit(name: str, value: float, lo: float, hi: float) -> None:
    if not math.isfinite(value) or not lo <= value <= hi:
        raise ValueError(f"{name} = {value}: expected a finite number in [{lo}, {hi}]")


# ------------------------------------------------------------------------------ transitions
def encode_transition(
    header: pb.Header, sample: Sample, episode: int, step: int, weights_version: int = 0
) -> bytes:
    f = sample.fields
    if sample.net == "bag":  # heights (m), one float channel
        img = np.ascontiguousarray(f["image"], np.float32)
        if img.ndim != 2:
            raise ValueError(f"bag transition image has shape {img.shape}: expected (H, W)")
        encoding, step_bytes = "32FC1", 4 * img.shape[1]
    else:
        img = np.ascontiguousarray(f["image"], np.uint8)
        if img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"transition image has shape {img.shape}: expected (H, W, 3)")
        encoding, step_bytes = "rgb8", 3 * img.shape[1]
    msg = pb.Transition(
        header=header,
        episode=episode,
        step=step,
        net=sample.net,
        target=float(f["target"]),
        weights_version=weights_version,
    )
    msg.image.timestamp.FromNanoseconds(header.time_ns)
    msg.image.frame_id = "top"
    msg.image.width, msg.image.height = img.shape[1], img.shape[0]
    msg.image.encoding = encoding
    msg.image.step = step_bytes
    msg.image.data = img.tobytes()
    for key in ("k", "u", "v", "s"):
        if key in f:
            setattr(msg, key, int(f[key]))
    if "a" in f:
        msg.action.extend(float(x) for x in np.asarray(f["a"]).ravel())
    return msg.SerializeToString()


def decode_transition(payload: bytes) -> tuple[pb.Header, Sample, dict[str, int]]:
    """(header, the replay sample, {"episode", "step", "weights_version"})."""
    m = _parse(pb.Transition, payload, MAX_TRANSITION_BYTES, "transition")
    if m.net not in NETS:
        raise ValueError(f"transition net = {m.net!r}: expected one of {list(NETS)}")
    im = m.image
    encoding, px = ("32FC1", 4) if m.net == "bag" else ("rgb8", 3)
    if im.encoding != encoding:
        raise ValueError(
            f"transition image.encoding = {im.encoding!r}: expected {encoding!r} for net {m.net!r}"
        )
    if not (16 <= im.width <= 1024 and im.height == im.width):
        raise ValueError(
            f"transition image is {im.width} x {im.height}: expected square, 16-1024 px"
        )
    data = im.data  # each read of a bytes field makes a new copy: read it once
    if im.step != px * im.width or len(data) != px * im.width * im.height:
        raise ValueError(
            f"transition image.data = {len(data)} bytes (step {im.step}): expected "
            f"{px * im.width * im.height} ({px * im.width} per row)"
        )
    # The arrays are views of one writable copy (the replay and the policies may write).
    if m.net == "bag":
        image = np.frombuffer(bytearray(data), np.float32).reshape(im.height, im.width)
        if not (np.isfinite(image).all() and 0.0 <= image.min() and image.max() <= MAX_HEIGHT):
            raise ValueError(f"transition image (heights): expected finite values in [0, "
                             f"{MAX_HEIGHT}] m")  # fmt: skip
        if m.target not in (0.0, 1.0):
            raise ValueError(f"transition target = {m.target}: expected 0 or 1 for net 'bag'")
    else:
        image = np.frombuffer(bytearray(data), np.uint8).reshape(im.height, im.width, 3)
    _check_unit("transition target", m.target, 0.0, 2.0)
    fields: dict[str, Any] = {"image": image, "target": np.float32(m.target)}
    if m.net in ("blow", "bag"):
        n = BAG_ACTIONS if m.net == "bag" else 2
        if len(m.action) != n:
            raise ValueError(f"transition action has {len(m.action)} values: expected {n} for "
                             f"net {m.net!r}")  # fmt: skip
        for i, a in enumerate(m.action):
            _check_unit(f"transition action[{i}]", a, -1.0, 1.0)
        fields["a"] = np.asarray(m.action, np.float32)
    else:
        rotations = {"grasp": 8, "pick": 8, "fling": 12}[m.net]
        limits = {"k": rotations, "u": im.width, "v": im.height}
        if m.net == "fling":
            limits["s"] = 8
        for key, hi in limits.items():
            val = getattr(m, key)
            if val >= hi:
                raise ValueError(f"transition {key} = {val}: expected < {hi} for net {m.net!r}")
            fields[key] = np.int64(val)
    meta = {"episode": m.episode, "step": m.step, "weights_version": m.weights_version}
    return m.header, Sample(m.net, fields), meta


# ------------------------------------------------------------------------------ step views
VIEW_KINDS = ("grasp", "blow", "fling", "pick", "bag-blow", "shake")
VIEW_POLICIES = ("learned", "explore", "heuristic")
_VIEW_LENGTHS = {"pixel": (0, 2), "points": (0, 4), "blower": (0, 4), "blow_action": (0, 2, 3)}
MAX_VIEW_AREAS = 1024
"""A bag view's side areas (20 fps over a few seconds)."""


def encode_view(
    header: pb.Header,
    *,
    image_jpeg: bytes,
    value_png: bytes | None = None,
    candidates: Any = (),
    side_jpeg: bytes | None = None,
    **fields: Any,
) -> bytes:
    """A StepView; ``fields`` are its scalar and repeated fields (see dextairity.proto)."""
    msg = pb.StepView(header=header, **fields)
    msg.image.timestamp.FromNanoseconds(header.time_ns)
    msg.image.frame_id, msg.image.format, msg.image.data = "top", "jpeg", image_jpeg
    if side_jpeg is not None:
        msg.side.timestamp.FromNanoseconds(header.time_ns)
        msg.side.frame_id, msg.side.format, msg.side.data = "side", "jpeg", side_jpeg
    if value_png is not None:
        msg.value_map.timestamp.FromNanoseconds(header.time_ns)
        msg.value_map.frame_id, msg.value_map.format = "top", "png"
        msg.value_map.data = value_png
    msg.candidates.extend(float(x) for x in np.asarray(candidates, np.float32).ravel())
    return msg.SerializeToString()


def decode_view(payload: bytes) -> pb.StepView:
    m = _parse(pb.StepView, payload, MAX_SMALL_BYTES, "step view")
    if m.kind not in VIEW_KINDS:
        raise ValueError(f"step view kind = {m.kind!r}: expected one of {list(VIEW_KINDS)}")
    if m.policy not in VIEW_POLICIES:
        raise ValueError(f"step view policy = {m.policy!r}: expected one of {list(VIEW_POLICIES)}")
    if m.image.format != "jpeg" or not m.image.data:
        raise ValueError(f"step view image.format = {m.image.format!r}: expected a 'jpeg' image")
    if m.value_map.data and m.value_map.format != "png":
        raise ValueError(f"step view value_map.format = {m.value_map.format!r}: expected 'png'")
    if not -1 <= m.blow < 64:
        raise ValueError(f"step view blow = {m.blow}: expected -1 (none) or a blow step >= 0")
    for name, allowed in _VIEW_LENGTHS.items():
        n = len(getattr(m, name))
        if n not in allowed:
            raise ValueError(f"step view {name} has {n} values: expected one of {list(allowed)}")
    per = BAG_ACTIONS if m.kind == "bag-blow" else 2
    if len(m.candidates) != per * len(m.scores):
        raise ValueError(
            f"step view has {len(m.candidates)} candidate values for {len(m.scores)} scores: "
            f"expected {per} per score"
        )
    if m.kind == "bag-blow" and len(m.blow_action) != BAG_ACTIONS:
        raise ValueError(f"step view blow_action has {len(m.blow_action)} values: expected "
                         f"{BAG_ACTIONS} for a bag blow")  # fmt: skip
    if m.side.data and m.side.format != "jpeg":
        raise ValueError(f"step view side.format = {m.side.format!r}: expected 'jpeg'")
    if len(m.areas) > MAX_VIEW_AREAS:
        raise ValueError(f"step view has {len(m.areas)} areas: expected at most {MAX_VIEW_AREAS}")
    if m.kind in ("bag-blow", "shake") and not (math.isfinite(m.threshold) and m.threshold > 0):
        raise ValueError(f"step view threshold = {m.threshold}: expected the bag's open "
                         "threshold (m^2, > 0)")  # fmt: skip
    values = [*m.pixel, m.angle, *m.points, *m.blower, *m.blow_action, *m.candidates, *m.scores,
              *m.areas]  # fmt: skip
    if not all(math.isfinite(x) for x in values):
        raise ValueError("step view geometry has a non-finite value: expected finite numbers")
    if any(a < 0 for a in m.areas):
        raise ValueError("step view areas: expected areas >= 0 m^2")
    _check_unit("step view coverage_before", m.coverage_before, 0.0, 2.0)
    _check_unit("step view coverage_after", m.coverage_after, 0.0, 2.0)
    return m


# ------------------------------------------------------------------------------ episodes
MAX_NOTES = 32
"""Entries an episode end's ``notes`` may hold."""


def encode_episode_end(header: pb.Header, **kw: Any) -> bytes:
    return pb.EpisodeEnd(header=header, **kw).SerializeToString()


def decode_episode_end(payload: bytes) -> pb.EpisodeEnd:
    m = _parse(pb.EpisodeEnd, payload, MAX_SMALL_BYTES, "episode end")
    for i, c in enumerate(list(m.coverage) + list(m.blow_coverage)):
        _check_unit(f"episode end coverage[{i}]", c, 0.0, 2.0)
    if m.complete and not m.coverage:
        raise ValueError("episode end coverage is empty: expected the start coverage at least")
    if len(m.notes) > MAX_NOTES:
        raise ValueError(f"episode end notes: {len(m.notes)} entries: expected at most {MAX_NOTES}")
    for k, v in m.notes.items():
        if not 0 < len(k) <= 64 or len(v) > 1024:
            raise ValueError(f"episode end note {k[:64]!r}: expected a key of 1-64 characters "
                             "and a value of at most 1,024")  # fmt: skip
    return m


def encode_ack(header: pb.Header, actor_id: str, episode: int) -> bytes:
    check_id("actor_id", actor_id)
    return pb.Ack(header=header, actor_id=actor_id, episode=episode).SerializeToString()


def decode_ack(payload: bytes) -> pb.Ack:
    m = _parse(pb.Ack, payload, MAX_SMALL_BYTES, "ack")
    check_id("ack actor_id", m.actor_id)
    return m


def encode_run_end(header: pb.Header, episodes: int, reason: str) -> bytes:
    if len(reason) > 1024:
        raise ValueError(f"run end reason: {len(reason)} characters: expected at most 1,024")
    return pb.RunEnd(header=header, episodes=episodes, reason=reason).SerializeToString()


def decode_run_end(payload: bytes) -> pb.RunEnd:
    m = _parse(pb.RunEnd, payload, MAX_SMALL_BYTES, "run end")
    if m.header.source_id != "learner":
        raise ValueError(
            f"run end header.source_id = {m.header.source_id[:64]!r}: expected 'learner'"
        )
    if len(m.reason) > 1024:
        raise ValueError(f"run end reason: {len(m.reason)} characters: expected at most 1,024")
    return m


# ------------------------------------------------------------------------------ weights
def encode_weights(
    header: pb.Header,
    version: int,
    blobs: dict[str, bytes],
    method: str,
    stage: str,
    episodes: int = 0,
    arch: dict[str, Any] | None = None,
    eps: dict[str, float] | None = None,
) -> bytes:
    """``arch``: {"width", "blocks", "images": {net: side}} (shared.policies.learned.arch_of);
    ``eps``: each network's exploration rate."""
    msg = pb.Weights(header=header, version=version, method=method, stage=stage, episodes=episodes)
    msg.eps.update({k: float(v) for k, v in (eps or {}).items()})
    for name, blob in blobs.items():
        msg.nets[name] = blob
    if arch is not None:
        msg.arch.width, msg.arch.blocks = int(arch["width"]), int(arch["blocks"])
        msg.arch.images.update({k: int(v) for k, v in arch["images"].items()})
    return msg.SerializeToString()


def decode_weights(payload: bytes) -> pb.Weights:
    m = _parse(pb.Weights, payload, MAX_WEIGHTS_BYTES, "weights")
    unknown = sorted(set(m.nets) - set(NETS))
    if unknown or not m.nets:
        raise ValueError(f"weights nets = {sorted(m.nets)}: expected some of {list(NETS)}")
    if not m.HasField("arch"):
        raise ValueError("weights arch is missing: expected the networks' width, blocks, images")
    missing = sorted(set(m.nets) - set(m.arch.images))
    if missing:
        raise ValueError(f"weights arch.images has no size for {missing}")
    for name, side in m.arch.images.items():
        if not 16 <= side <= 2048:
            raise ValueError(f"weights arch.images[{name!r}] = {side}: expected 16-2048 px")
    for name, e in m.eps.items():
        _check_unit(f"weights eps[{name!r}]", e, 0.0, 1.0)
    return m


def weights_arch(m: pb.Weights) -> dict[str, Any]:
    """A decoded Weights message's architecture as a plain dict (compare with arch_of)."""
    return {
        "width": int(m.arch.width),
        "blocks": int(m.arch.blocks),
        "images": {k: int(v) for k, v in sorted(m.arch.images.items())},
    }


METRIC_MAPS = ("replay_sizes", "losses", "updates", "eps", "source_roles", "val_sizes",
               "val_losses")  # fmt: skip
"""LearnerMetrics' map fields."""


def encode_metrics(header: pb.Header, **kw: Any) -> bytes:
    maps = {k: kw.pop(k) for k in METRIC_MAPS if k in kw}
    msg = pb.LearnerMetrics(header=header, **kw)
    for k, d in maps.items():
        getattr(msg, k).update(d)
    return msg.SerializeToString()


def decode_metrics(payload: bytes) -> pb.LearnerMetrics:
    return _parse(pb.LearnerMetrics, payload, MAX_SMALL_BYTES, "metrics")
