"""Episodes on disk: one MCAP file per episode, written as its messages arrive, readable by
Foxglove and Rerun, and recoverable after a crash.

Usage::

    w = EpisodeWriter("runs/r1/episodes", source="actor-0", episode=7, run_config={...})
    w.transition(payload)                    # each as it arrives (image on /camera/top/<net>)
    w.view(payload)                          # each step view (images on /view/top, /view/value)
    path = w.finish(end, stored=12)          # the EpisodeEnd; the summary and index are written
    ep = read_episode(path)                  # {"transitions", "views", "end", "metadata"}
    meta, end = read_episode_end(path)       # just the metadata and the EpisodeEnd
    n = recover("broken.mcap", "fixed.mcap") # every complete message of a truncated file
    m = MetricsLog("runs/r1/learner"); m.write(payload); m.close()   # the learner's metrics
    read_metrics("runs/r1/learner")          # every LearnerMetrics of every learner start

Topics: ``/transition/<net>`` (dextairity.Transition, its image moved out to the next topic),
``/camera/top/<net>`` (foxglove.RawImage: what the network saw, shown as is by viewers),
``/view/step`` (dextairity.StepView without its images), ``/view/top`` (foxglove
CompressedImage, JPEG: the camera before every primitive), ``/view/value`` (foxglove
CompressedImage, 8-bit PNG: a learned choice's value map), ``/episode`` (dextairity.EpisodeEnd).
Metadata records: ``run_config`` and ``episode`` (source, episode number and, once finished,
method, task, seed, complete, and ``stored``: how many episodes the learner held before it).
Chunks are 1 MiB (about one episode of blow images): a crash loses at most the open chunk.

The learner's metrics go to ``learner/metrics-<start time>.mcap`` (``/learner/metrics``,
dextairity.LearnerMetrics), unchunked and flushed per message: a crash loses none.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.well_known import MessageEncoding
from mcap.writer import Writer as McapWriter
from mcap_protobuf.schema import build_file_descriptor_set

from shared.schema import dextairity_pb2 as pb
from shared.schema.messages import decode_transition
from shared.validation import check_id

IMAGE_FIELD = pb.Transition.DESCRIPTOR.fields_by_name["image"].number
CHUNK_BYTES = 1 << 20
"""An episode file's chunks: each closes with a compression and a CRC of its bytes, so 64 kB
chunks closed one per 49 kB blow image (102 us per transition stored, by bench transport's
writer); 1 MB chunks hold ~20 (59 us). The learner writes an episode whole, in one go."""


def episode_path(root: str | os.PathLike[str], source: str, episode: int) -> Path:
    check_id("source", source)
    return Path(root) / source / f"{int(episode):06d}.mcap"


_DESCRIPTOR_SETS: dict[str, bytes] = {}
"""Each message type's serialised FileDescriptorSet (an MCAP schema's data), made once: an
episode file registers ten."""


def _register(w: McapWriter, cls: Any) -> int:
    name = cls.DESCRIPTOR.full_name
    data = _DESCRIPTOR_SETS.get(name)
    if data is None:
        data = _DESCRIPTOR_SETS[name] = build_file_descriptor_set(cls).SerializeToString()
    return w.register_schema(name=name, encoding="protobuf", data=data)


def write_proto(w: McapWriter, schemas: dict[str, int], channels: dict[str, int], topic: str,
                msg: Any, t: int, seq: int, data: bytes | None = None) -> None:  # fmt: skip
    """One protobuf message on ``topic`` of MCAP writer ``w``, its schema and channel
    registered on first use (``schemas`` and ``channels``: the writer's ids so far);
    ``data``: ``msg`` already serialised (``msg`` may then be its class)."""
    if topic not in channels:
        cls = msg if isinstance(msg, type) else type(msg)
        name = cls.DESCRIPTOR.full_name
        if name not in schemas:
            schemas[name] = _register(w, cls)
        channels[topic] = w.register_channel(topic, MessageEncoding.Protobuf, schemas[name])
    w.add_message(channels[topic], t, msg.SerializeToString() if data is None else data, t, seq)


def _varint(data: bytes, i: int) -> tuple[int, int]:
    """The protobuf varint at ``data[i]`` and the index after it."""
    value, shift = 0, 0
    while True:
        b = data[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if b < 0x80:
            return value, i


def _split_field(payload: bytes, number: int) -> tuple[bytes, bytes]:
    """A serialised protobuf message's length-delimited field ``number`` (its bytes: a
    sub-message's serialisation) and the message without it; (b"", payload) if absent. The
    message's fields are concatenated records, so cutting one out leaves a valid message."""
    i, n = 0, len(payload)
    while i < n:
        start = i
        key, i = _varint(payload, i)
        wire = key & 7
        if wire == 0:
            _, i = _varint(payload, i)
        elif wire == 1:
            i += 8
        elif wire == 5:
            i += 4
        elif wire == 2:
            length, i = _varint(payload, i)
            if key >> 3 == number:
                return payload[i : i + length], payload[:start] + payload[i + length :]
            i += length
        else:
            raise ValueError(f"protobuf wire type {wire} at byte {start}: not a valid record")
    return b"", payload


class EpisodeWriter:
    def __init__(
        self,
        root: str | os.PathLike[str],
        source: str,
        episode: int,
        run_config: dict[str, Any] | None = None,
        staged: bool = False,
    ) -> None:
        """``staged``: written under ``NAME.mcap.part`` and renamed into place by ``finish``, so
        the episode's name never holds a partial file (the learner's store)."""
        self.path = episode_path(root, source, episode)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._open_path = self.path.with_name(self.path.name + ".part") if staged else self.path
        self._file = self._open_path.open("wb")
        self._w = McapWriter(self._file, chunk_size=CHUNK_BYTES)
        self._w.start(profile="", library="dextairity")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.source, self.episode, self.count, self.views = source, int(episode), 0, 0
        cfg = {k: json.dumps(v) for k, v in (run_config or {}).items()}
        self._w.add_metadata("run_config", cfg)

    def _write(self, topic: str, msg: Any, t: int, seq: int, data: bytes | None = None) -> None:
        write_proto(self._w, self._schemas, self._channels, topic, msg, t, seq, data)

    def transition(self, payload: bytes) -> None:
        """Record one transition, as its (validated) payload arrived: its image's bytes as
        they are on ``/camera/top/<net>``, the rest on ``/transition/<net>`` (cut apart, not
        parsed and serialised again: the learner stores thousands a second)."""
        image, rest = _split_field(payload, IMAGE_FIELD)
        msg = pb.Transition.FromString(rest)
        t = msg.header.time_ns
        self._write(f"/camera/top/{msg.net}", RawImage, t, self.count, image)
        self._write(f"/transition/{msg.net}", pb.Transition, t, self.count, rest)
        self.count += 1

    def view(self, payload: bytes) -> None:
        """Record one step view, as its (validated) payload arrived."""
        msg = pb.StepView.FromString(payload)
        t = msg.header.time_ns
        image = CompressedImage()
        image.CopyFrom(msg.image)
        msg.ClearField("image")
        self._write("/view/top", image, t, self.views)
        if msg.HasField("value_map"):
            value = CompressedImage()
            value.CopyFrom(msg.value_map)
            msg.ClearField("value_map")
            self._write("/view/value", value, t, self.views)
        self._write("/view/step", msg, t, self.views)
        self.views += 1

    def finish(self, end: pb.EpisodeEnd, stored: int | None = None) -> Path:
        self._write("/episode", end, end.header.time_ns, 0)
        extra = {} if stored is None else {"stored": str(int(stored))}
        self._w.add_metadata(
            "episode",
            extra
            | {
                "source": self.source,
                "episode": str(self.episode),
                "method": end.method,
                "task": end.task,
                "seed": str(end.seed),
                "complete": str(bool(end.complete)).lower(),
                "transitions": str(self.count),
                "views": str(self.views),
            },
        )
        self._w.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        if self._open_path != self.path:
            os.replace(self._open_path, self.path)
        return self.path

    def discard(self) -> None:
        """Close and remove what was written (a store that failed)."""
        self.abandon()
        self._open_path.unlink(missing_ok=True)

    def abandon(self) -> None:
        """Close without an end (the file stays, truncated: ``recover`` reads it). A close
        that cannot write its last bytes (a full disk) still closes."""
        try:
            self._file.close()
        except OSError:
            pass  # the descriptor is closed; the file is cut short, as abandoned files are


def read_episode(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Every message of an episode file, decoded: transitions (header, Sample, meta) and step
    views (StepView with its images) in order, the EpisodeEnd (or None) and the metadata."""
    out: dict[str, Any] = {"transitions": [], "views": [], "end": None, "metadata": {}}
    images: dict[tuple[str, int], Any] = {}
    view_images: dict[tuple[str, int], CompressedImage] = {}
    with open(path, "rb") as f:
        for rec in make_reader(f).iter_metadata():
            out["metadata"][rec.name] = dict(rec.metadata)
        f.seek(0)
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            topic, data = channel.topic, message.data
            if topic.startswith("/camera/top/"):
                images[topic.rsplit("/", 1)[1], message.sequence] = RawImage.FromString(data)
            elif topic.startswith("/transition/"):
                full = pb.Transition.FromString(data)
                full.image.CopyFrom(images.pop((topic.rsplit("/", 1)[1], message.sequence)))
                out["transitions"].append(decode_transition(full.SerializeToString()))
            elif topic in ("/view/top", "/view/value"):
                view_images[topic, message.sequence] = CompressedImage.FromString(data)
            elif topic == "/view/step":
                view = pb.StepView.FromString(data)
                view.image.CopyFrom(view_images.pop(("/view/top", message.sequence)))
                value = view_images.pop(("/view/value", message.sequence), None)
                if value is not None:
                    view.value_map.CopyFrom(value)
                out["views"].append(view)
            elif topic == "/episode":
                out["end"] = pb.EpisodeEnd.FromString(data)
    out["views"].sort(key=lambda v: v.index)
    return out


def read_episode_end(path: str | os.PathLike[str]) -> tuple[dict[str, Any], pb.EpisodeEnd | None]:
    """An episode file's metadata and its EpisodeEnd (None if it has none), without decoding
    its images: what training curves need from each of thousands of files."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        meta = {rec.name: dict(rec.metadata) for rec in reader.iter_metadata()}
        f.seek(0)
        end = None
        for _s, _c, message in make_reader(f).iter_messages(topics=["/episode"]):
            end = pb.EpisodeEnd.FromString(message.data)
    return meta, end


class MetricsLog:
    """One learner start's metrics: an unchunked MCAP file, flushed after every message."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        Path(root).mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
        self.path = Path(root) / f"metrics-{stamp}-{os.getpid()}.mcap"
        self._file = self.path.open("wb")
        self._w = McapWriter(self._file, use_chunking=False)
        self._w.start(profile="", library="dextairity")
        schema = _register(self._w, pb.LearnerMetrics)
        self._channel = self._w.register_channel(
            "/learner/metrics", MessageEncoding.Protobuf, schema
        )
        self._seq = 0

    def write(self, payload: bytes) -> None:
        t = pb.LearnerMetrics.FromString(payload).header.time_ns
        self._w.add_message(self._channel, t, payload, t, self._seq)
        self._seq += 1
        self._file.flush()

    def close(self) -> None:
        self._w.finish()
        self._file.close()


def read_metrics(root: str | os.PathLike[str]) -> list[pb.LearnerMetrics]:
    """Every LearnerMetrics in ``root``'s metrics files (a file cut by a crash too), by time."""
    out = []
    for path in sorted(Path(root).glob("metrics-*.mcap")):
        with open(path, "rb") as f:
            try:
                for rec in StreamReader(f, skip_magic=False).records:
                    if isinstance(rec, Message):
                        out.append(pb.LearnerMetrics.FromString(rec.data))
            except (McapError, EOFError, ValueError, OSError):
                pass  # the tail a crash cut off
    return sorted(out, key=lambda m: m.header.time_ns)


def recover(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> int:
    """Rewrite the readable part of a (truncated) MCAP file as a valid file; returns the number
    of messages kept. Metadata records are kept too."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    metadata: list[Metadata] = []
    with open(src, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    messages.append(rec)
                elif isinstance(rec, Metadata):
                    metadata.append(rec)
        except (McapError, EOFError, ValueError, OSError) as e:
            if not messages and not schemas:
                raise ValueError(f"{src}: nothing readable to recover ({e})") from None
        except Exception as e:  # a chunk cut in the middle decompresses to garbage
            if not messages and not schemas:
                raise ValueError(f"{src}: nothing readable to recover ({e})") from None
    with open(dst, "wb") as f:
        w = McapWriter(f, chunk_size=CHUNK_BYTES)
        w.start(profile="", library="dextairity recover")
        sid = {i: w.register_schema(s.name, s.encoding, s.data) for i, s in schemas.items()}
        cid = {
            i: w.register_channel(c.topic, c.message_encoding, sid.get(c.schema_id, 0), c.metadata)
            for i, c in channels.items()
            if c.schema_id in sid or c.schema_id == 0
        }
        kept = 0
        for m in messages:
            if m.channel_id in cid:
                w.add_message(cid[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
                kept += 1
        for md in metadata:
            w.add_metadata(md.name, md.metadata)
        w.finish()
    return kept
