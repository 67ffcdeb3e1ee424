"""Episode MCAP files: what is written reads back, and a truncated file is recovered."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader

from shared.recording.episodes import CHUNK_BYTES, EpisodeWriter, read_episode, recover
from shared.schema.messages import (
    Headers,
    Sample,
    decode_episode_end,
    encode_episode_end,
    encode_transition,
)


def _write(tmp_path, n: int, finish: bool = True):
    h = Headers("run-1", "actor-0")
    rng = np.random.default_rng(0)
    w = EpisodeWriter(tmp_path / "episodes", "actor-0", 3, run_config={"task": "normal-rect"})
    sent = []
    for step in range(n):
        img = rng.integers(0, 256, (128, 128, 3), dtype=np.uint8)  # incompressible
        s = Sample(
            "blow",
            {
                "image": img,
                "a": np.array([0.1, -0.2], np.float32),
                "target": np.float32(0.5 + 0.01 * step),
            },
        )
        payload = encode_transition(h.next(), s, episode=3, step=step, weights_version=step // 2)
        w.transition(payload)
        sent.append(s)
    if not finish:
        w.abandon()
        return w.path, sent
    end = decode_episode_end(
        encode_episode_end(
            h.next(),
            episode=3,
            method="dextairity",
            task="normal-rect",
            seed=42,
            coverage=[0.3, 0.6],
            transitions=n,
            complete=True,
        )
    )
    return w.finish(end), sent


def test_an_episode_file_holds_what_was_sent(tmp_path) -> None:
    path, sent = _write(tmp_path, 6)
    assert path == tmp_path / "episodes" / "actor-0" / "000003.mcap"
    ep = read_episode(path)
    assert len(ep["transitions"]) == 6
    for (header, sample, meta), want in zip(ep["transitions"], sent, strict=True):
        np.testing.assert_array_equal(sample.fields["image"], want.fields["image"])
        assert sample.fields["target"] == want.fields["target"]
        assert meta["episode"] == 3 and header.source_id == "actor-0"
    assert [m["step"] for _, _, m in ep["transitions"]] == list(range(6))
    assert [m["weights_version"] for _, _, m in ep["transitions"]] == [0, 0, 1, 1, 2, 2]
    assert ep["end"].seed == 42 and list(ep["end"].coverage) == pytest.approx([0.3, 0.6])
    assert ep["metadata"]["episode"]["complete"] == "true"
    assert ep["metadata"]["run_config"] == {"task": '"normal-rect"'}
    with open(path, "rb") as f:  # viewers see the images as foxglove.RawImage
        summary = make_reader(f).get_summary()
    topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert topics["/camera/top/blow"] == "foxglove.RawImage"
    assert topics["/transition/blow"] == "dextairity.Transition"


def test_a_truncated_file_is_recovered_with_its_complete_messages(tmp_path) -> None:
    n_sent = 3 * CHUNK_BYTES // (128 * 128 * 3) + 2  # three chunks and some
    path, sent = _write(tmp_path, n_sent, finish=False)  # crash: no summary, open chunk lost
    size = path.stat().st_size
    assert size > 2 * CHUNK_BYTES, "the test needs several chunks"
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: size - 1000])
    with pytest.raises(Exception):  # noqa: B017 - the plain reader cannot use it
        read_episode(cut)
    fixed = tmp_path / "fixed.mcap"
    kept = recover(cut, fixed)
    ep = read_episode(fixed)
    n = len(ep["transitions"])
    assert 1 <= n < n_sent and kept in (2 * n, 2 * n + 1)  # an image may precede its lost pair
    for (_, sample, _meta), want in zip(ep["transitions"], sent, strict=False):
        np.testing.assert_array_equal(sample.fields["image"], want.fields["image"])
    assert [m["step"] for _, _, m in ep["transitions"]] == list(range(len(ep["transitions"])))
    assert ep["metadata"]["run_config"] == {"task": '"normal-rect"'}
    with pytest.raises(ValueError, match="nothing readable"):
        (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
        recover(tmp_path / "junk.mcap", tmp_path / "out.mcap")


def test_an_outbox_episode_cut_mid_record_is_closed_cleanly(tmp_path) -> None:
    from shared.transport.outbox import END, TRANSITION, Outbox

    box = Outbox(tmp_path)
    e = box.begin()
    box.append(e, TRANSITION, b"first")
    box.append(e, TRANSITION, b"second-record-payload")
    path = tmp_path / "outbox" / f"{e:06d}.log"
    path.write_bytes(path.read_bytes()[:-7])  # killed while writing the second record
    box2 = Outbox(tmp_path)  # the restarted actor
    assert box2.begin() == e + 1  # the cut episode's number is never reused
    ((cut, recs),) = box2.abandoned()
    assert cut == e and recs == [(TRANSITION, b"first")]
    assert box2.close_abandoned(e, b"the-end") == 1
    assert box2.abandoned() == []
    assert box2.unacked() == [(e, [(TRANSITION, b"first"), (END, b"the-end")])]
    assert box2.ack(e) and box2.pending() == 0


def test_a_camera_log_keeps_every_frame_its_depth_calibration_and_events(tmp_path) -> None:
    """A robot episode's camera streams: colour (JPEG: within a few levels off the edges), depth
    exactly,
    the calibration once per camera, labels and events in time order; a truncated file's
    whole chunks are read back by episodes.recover."""
    from shared.recording.cameras import CameraLog, CameraModel, read_camera_log
    from shared.recording.episodes import recover

    rng = np.random.default_rng(0)
    top = CameraModel((900.0, 901.0, 640.0, 400.0), (0.1, -0.05, 0.0, 0.0, 0.01),
                      tuple(tuple(r) for r in np.eye(4)))  # fmt: skip
    log = CameraLog(tmp_path / "cams", 1_001_900_003, {"top": top, "front": CameraModel(None)},
                    {"who": "ada"})  # fmt: skip
    frames = []
    n = 24  # of 77 kB depth images each: several chunks
    for k in range(n):
        rgb = np.full((120, 160, 3), 10 * k, np.uint8)
        rgb[10:30, 20:50] = (200, 30, 60)
        depth = rng.uniform(0.5, 1.5, (120, 160)).astype(np.float32)
        log.frame("top", rgb, depth, 1_000 + 10 * k, label=f"step {k}")
        log.frame("front", rgb[:, ::-1].copy(), None, 1_000 + 10 * k, label=f"step {k}")
        log.event(f"did {k}", 1_005 + 10 * k)
        frames.append((rgb, depth))
    with pytest.raises(ValueError, match="camera = 'side'"):
        log.frame("side", rgb, None, 2_000)
    with pytest.raises(ValueError, match=r"depth \(2, 2\)"):
        log.frame("top", rgb, np.zeros((2, 2), np.float32), 2_000)
    path = log.finish()
    assert path.name == "1001900003.mcap"
    got = read_camera_log(path)
    assert [f["label"] for f in got["frames"]["top"]] == [f"step {k}" for k in range(n)]
    for (rgb, depth), f in zip(frames, got["frames"]["top"], strict=True):
        err = np.abs(f["rgb"].astype(int) - rgb)
        assert err.mean() < 2 and err[14:26, 24:46].max() <= 12  # JPEG: off only at edges
        assert np.array_equal(f["depth"], depth)
    assert all(f["depth"] is None for f in got["frames"]["front"])
    cal = got["calibration"]["top"]
    assert list(cal.K) == [900.0, 0.0, 640.0, 0.0, 901.0, 400.0, 0.0, 0.0, 1.0]
    assert list(cal.D) == pytest.approx([0.1, -0.05, 0.0, 0.0, 0.01])
    assert (cal.width, cal.height) == (160, 120) and len(got["calibration"]["front"].K) == 0
    assert [m for _t, m in got["events"]] == [f"did {k}" for k in range(n)]
    assert got["metadata"]["episode"] == {"seed": "1001900003", "who": "ada"}
    # A crash: the file cut short keeps its whole messages.
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    kept = recover(cut, tmp_path / "fixed.mcap")
    assert 0 < kept < 3 * n + 1
    part = read_camera_log(tmp_path / "fixed.mcap")
    assert part["metadata"]["episode"]["who"] == "ada" and len(part["frames"]["top"]) >= 3


@pytest.mark.parametrize("net", ["blow", "grasp", "bag"])
def test_a_transition_is_cut_into_its_image_and_the_rest_without_reencoding(net) -> None:
    """What the episode file stores for a transition, cut from its payload's bytes: the image
    is exactly the RawImage's serialisation and the rest parses to the same message without
    it (every field, every net's layout)."""
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    from shared.recording.episodes import IMAGE_FIELD, _split_field
    from shared.schema import dextairity_pb2 as pb

    rng = np.random.default_rng(1)
    if net == "bag":
        image = rng.uniform(0, 1, (32, 32)).astype(np.float32)
        fields = {"image": image, "a": np.array([0.1, 0.2, -0.3], np.float32), "target": 1.0}
    elif net == "grasp":
        fields = {"image": rng.integers(0, 256, (64, 64, 3), dtype=np.uint8), "k": 3, "u": 60,
                  "v": 2, "target": np.float32(0.7)}  # fmt: skip
    else:
        fields = {"image": rng.integers(0, 256, (128, 128, 3), dtype=np.uint8),
                  "a": np.array([0.5, -1.0], np.float32), "target": np.float32(0.25)}  # fmt: skip
    payload = encode_transition(Headers("r", "a0").next(), Sample(net, fields), 2**40, 7, 300)
    image, rest = _split_field(payload, IMAGE_FIELD)
    whole = pb.Transition.FromString(payload)
    assert RawImage.FromString(image) == whole.image
    assert image == whole.image.SerializeToString()
    cut = pb.Transition.FromString(rest)
    assert not cut.HasField("image") and len(rest) == len(payload) - len(image) - 3 - (
        len(image) >= 1 << 14
    )  # the tag and a 2- or 3-byte length went with it
    whole.ClearField("image")
    assert cut == whole
    assert _split_field(rest, IMAGE_FIELD) == (b"", rest)  # no such field: unchanged
    with pytest.raises((ValueError, IndexError)):
        _split_field(b"\x0f\x01", IMAGE_FIELD)  # wire type 7 does not exist
