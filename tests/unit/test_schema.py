"""Messages and key expressions: round trips, and every kind of bad input refused by name."""

from __future__ import annotations

import numpy as np
import pytest

from shared.schema import dextairity_pb2 as pb
from shared.schema import keys
from shared.schema.generate import main as generate_main
from shared.schema.messages import (
    MAX_TRANSITION_BYTES,
    SCHEMA_VERSION,
    Headers,
    Sample,
    decode_ack,
    decode_episode_end,
    decode_metrics,
    decode_transition,
    decode_weights,
    encode_ack,
    encode_episode_end,
    encode_metrics,
    encode_transition,
    encode_weights,
    weights_arch,
)


def _image(side: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (side, side, 3), dtype=np.uint8)


SAMPLES = {
    "grasp": {"image": _image(64), "k": 7, "u": 63, "v": 0, "target": 0.8},
    "pick": {"image": _image(32), "k": 3, "u": 5, "v": 9, "target": 0.4},
    "fling": {"image": _image(64), "k": 11, "s": 7, "u": 1, "v": 2, "target": 1.01},
    "blow": {"image": _image(128), "a": np.array([-1.0, 0.25], np.float32), "target": 0.0},
}


@pytest.mark.parametrize("net", sorted(SAMPLES))
def test_transition_round_trip(net: str) -> None:
    h = Headers("run-1", "actor-0")
    payload = encode_transition(
        h.next(), Sample(net, SAMPLES[net]), episode=4, step=2, weights_version=17
    )
    header, sample, meta = decode_transition(payload)
    assert (header.schema_version, header.run_id, header.source_id, header.seq) == (
        SCHEMA_VERSION,
        "run-1",
        "actor-0",
        0,
    )
    assert header.time_ns > 1.7e18
    assert meta == {"episode": 4, "step": 2, "weights_version": 17}
    assert sample.net == net
    want = SAMPLES[net]
    assert set(sample.fields) == set(want)
    np.testing.assert_array_equal(sample.fields["image"], want["image"])
    assert sample.fields["target"] == np.float32(want["target"])
    for k in ("k", "u", "v", "s", "a"):
        if k in want:
            np.testing.assert_array_equal(sample.fields[k], want[k])
    # The image is a Foxglove RawImage: viewers show it as it is.
    msg = pb.Transition.FromString(payload)
    assert msg.image.encoding == "rgb8" and msg.image.width == want["image"].shape[1]


def test_headers_count_without_gaps() -> None:
    h = Headers("r", "learner")
    assert [h.next().seq for _ in range(3)] == [0, 1, 2]
    with pytest.raises(ValueError, match=r"source_id = 'a/b'"):
        Headers("r", "a/b")
    with pytest.raises(ValueError, match=r"run_id = ''"):
        Headers("", "x")


def _transition(**overrides) -> bytes:
    msg = pb.Transition.FromString(
        encode_transition(Headers("r", "a").next(), Sample("grasp", SAMPLES["grasp"]), 0, 0)
    )
    for path, value in overrides.items():
        obj = msg
        *parents, leaf = path.split(".")
        for p in parents:
            obj = getattr(obj, p)
        if isinstance(value, list):
            del getattr(obj, leaf)[:]
            getattr(obj, leaf).extend(value)
        else:
            setattr(obj, leaf, value)
    return msg.SerializeToString()


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"header.schema_version": 1}, r"schema_version = 1: this program speaks schema version 2"),
        ({"header.source_id": "x y"}, r"header.source_id = 'x y'"),
        ({"net": "kick"}, r"net = 'kick': expected one of"),
        ({"k": 8}, r"k = 8: expected < 8 for net 'grasp'"),
        ({"u": 64}, r"u = 64: expected < 64"),
        ({"target": float("nan")}, r"target = nan: expected a finite number"),
        ({"target": 3.0}, r"target = 3.0"),
        ({"image.encoding": "bgr8"}, r"image.encoding = 'bgr8': expected 'rgb8'"),
        ({"image.height": 32}, r"image is 64 x 32: expected square"),
        ({"image.data": b"\x00" * 10}, r"image.data = 10 bytes"),
    ],
)
def test_bad_transitions_are_refused_by_name(overrides: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        decode_transition(_transition(**overrides))


def test_malformed_and_oversize_payloads_are_refused() -> None:
    with pytest.raises(ValueError, match=r"transition payload is malformed"):
        decode_transition(b"\xff\xff\xff\xff garbage")
    with pytest.raises(ValueError, match=r"oversize"):
        decode_transition(b"\x00" * (MAX_TRANSITION_BYTES + 1))
    with pytest.raises(ValueError, match=r"expected bytes"):
        decode_transition("text")  # type: ignore[arg-type]
    blow = dict(SAMPLES["blow"], a=np.array([0.0, 1.5], np.float32))
    with pytest.raises(ValueError, match=r"action\[1\] = 1.5"):
        decode_transition(encode_transition(Headers("r", "a").next(), Sample("blow", blow), 0, 0))


def test_small_messages_round_trip() -> None:
    h = Headers("r", "actor-2")
    end = decode_episode_end(
        encode_episode_end(
            h.next(),
            episode=9,
            method="dextairity",
            task="normal-rect",
            seed=3,
            coverage=[0.4, 0.7],
            blow_coverage=[0.5, 0.6, 0.6, 0.7],
            transitions=5,
            complete=True,
        )
    )
    assert end.episode == 9 and list(end.coverage) == pytest.approx([0.4, 0.7])
    assert end.header.seq == 0 and end.complete
    ack = decode_ack(encode_ack(Headers("r", "learner").next(), "actor-2", 9))
    assert (ack.actor_id, ack.episode) == ("actor-2", 9)
    arch = {"width": 32, "blocks": 2, "images": {"grasp": 256, "blow": 128}}
    w = decode_weights(
        encode_weights(
            h.next(), 12, {"grasp": b"abc", "blow": b"de"}, "dextairity", "both", 3, arch
        )
    )
    assert w.version == 12 and dict(w.nets) == {"grasp": b"abc", "blow": b"de"}
    assert weights_arch(w) == arch and w.episodes == 3
    with pytest.raises(ValueError, match=r"weights nets = \['kick'\]"):
        decode_weights(encode_weights(h.next(), 1, {"kick": b""}, "dextairity", "both", 0, arch))
    with pytest.raises(ValueError, match="weights arch is missing"):
        decode_weights(encode_weights(h.next(), 1, {"grasp": b""}, "dextairity", "both"))
    small = {"width": 8, "blocks": 0, "images": {"grasp": 256}}
    with pytest.raises(ValueError, match=r"arch.images has no size for \['blow'\]"):
        decode_weights(
            encode_weights(h.next(), 1, {"grasp": b"", "blow": b""}, "d", "both", 0, small)
        )
    m = decode_metrics(
        encode_metrics(h.next(), episodes=3, replay_sizes={"blow": 60}, losses={"blow": 0.1})
    )
    assert m.episodes == 3 and m.replay_sizes["blow"] == 60
    with pytest.raises(ValueError, match=r"coverage\[1\] = 5.0"):
        decode_episode_end(encode_episode_end(h.next(), coverage=[0.1, 5.0], complete=True))


def test_key_expressions() -> None:
    assert keys.transitions("r1", "actor-0") == "dextairity/r1/transitions/actor-0"
    assert keys.transitions("r1", "*") == "dextairity/r1/transitions/*"
    assert keys.weights_latest("r1") == "dextairity/r1/weights/latest"
    assert keys.alive("r1", "actor", "a") == "dextairity/r1/alive/actor/a"
    assert keys.source_of(keys.episodes("r1", "actor-7")) == "actor-7"
    with pytest.raises(ValueError, match=r"run = '\*'"):
        keys.weights("*")
    with pytest.raises(ValueError, match=r"role = 'boss'"):
        keys.alive("r1", "boss", "a")
    with pytest.raises(ValueError, match=r"source = 'a\*\*'"):
        keys.transitions("r1", "a**")


def test_generated_module_matches_the_proto(capsys) -> None:
    assert generate_main(["--check"]) == 0, capsys.readouterr().out


def test_a_bag_transition_carries_heights_three_actions_and_an_open_label() -> None:
    """The bag network's sample: the top camera's heights as a 32FC1 RawImage (what Foxglove
    and Rerun show as depth), the normalised (p_y, p_z, r_x), and 1/0 for open/not."""
    h = Headers("r", "actor-0")
    heights = np.random.default_rng(1).uniform(0.0, 0.9, (64, 64)).astype(np.float32)
    fields = {"image": heights, "a": np.array([0.5, -1.0, 0.25], np.float32), "target": 1.0}
    payload = encode_transition(h.next(), Sample("bag", fields), episode=2, step=1)
    msg = pb.Transition.FromString(payload)
    assert msg.image.encoding == "32FC1" and msg.image.step == 4 * 64
    _, sample, _ = decode_transition(payload)
    assert sample.net == "bag" and sample.fields["image"].dtype == np.float32
    np.testing.assert_array_equal(sample.fields["image"], heights)
    np.testing.assert_array_equal(sample.fields["a"], fields["a"])

    def bad(**change) -> str:
        m = pb.Transition.FromString(payload)
        for k, v in change.items():
            if k == "action":
                del m.action[:]
                m.action.extend(v)
            elif k.startswith("image."):
                setattr(m.image, k[6:], v)
            else:
                setattr(m, k, v)
        with pytest.raises(ValueError) as e:
            decode_transition(m.SerializeToString())
        return str(e.value)

    assert "expected '32FC1' for net 'bag'" in bad(**{"image.encoding": "rgb8"})
    assert "expected 0 or 1 for net 'bag'" in bad(target=0.5)
    assert "action has 2 values: expected 3" in bad(action=[0.0, 0.0])
    tall = heights.copy()
    tall[0, 0] = 7.0
    assert "heights" in bad(**{"image.data": tall.tobytes()})


def test_a_bag_view_round_trips_its_areas_threshold_and_side_camera() -> None:
    from shared.schema.messages import decode_view, encode_view

    h = Headers("r", "actor-0")
    common = dict(image_jpeg=b"\xff\xd8top", kind="bag-blow", policy="learned", episode=1,
                  index=0, blow=0, coverage_before=0.5, coverage_after=1.1)  # fmt: skip
    v = decode_view(encode_view(h.next(), side_jpeg=b"\xff\xd8side", blow_action=[0.1, 0.2, 0.3],
                                candidates=[0.0] * 6, scores=[0.1, 0.2], areas=[0.05, 0.06],
                                threshold=0.05, **common))  # fmt: skip
    assert list(v.areas) == pytest.approx([0.05, 0.06]) and v.threshold == pytest.approx(0.05)
    assert v.side.data == b"\xff\xd8side" and v.side.format == "jpeg"
    with pytest.raises(ValueError, match="blow_action has 2 values: expected 3"):
        decode_view(encode_view(h.next(), blow_action=[0.1, 0.2], threshold=0.05, **common))
    with pytest.raises(ValueError, match="expected 3 per score"):
        decode_view(encode_view(h.next(), blow_action=[0.1, 0.2, 0.3], candidates=[0.0] * 4,
                                scores=[0.1, 0.2], threshold=0.05, **common))  # fmt: skip
    with pytest.raises(ValueError, match=r"threshold = 0\.0"):
        decode_view(encode_view(h.next(), blow_action=[0.1, 0.2, 0.3], **common))
