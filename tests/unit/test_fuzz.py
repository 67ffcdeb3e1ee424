"""Every decoder fuzzed (hypothesis): garbage, mutated valid messages and messages built from
random field values are accepted whole or refused with a ValueError naming the field; nothing
else escapes; and the learner counts each refusal."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.learner.service import LearnerService, LearnerServiceConfig
from shared.benchmarks.fuzz import (
    DECODERS,
    FuzzBenchConfig,
    format_report,
    judge,
    mutate,
    run_fuzz_bench,
    valid_payloads,
)
from shared.learning.learner import LearnerConfig
from shared.schema import dextairity_pb2 as pb
from shared.schema import keys
from shared.schema import messages as M

SEEDS = valid_payloads()
KINDS = st.sampled_from(sorted(DECODERS))


def cases(n: int) -> settings:
    """n examples, the same ones on every run (derandomised: CI replays what passed here),
    no example database written, no deadline on this shared machine."""
    return settings(
        max_examples=n,
        derandomize=True,
        database=None,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    )


def test_the_seed_messages_are_valid_and_the_same_on_every_call():
    for kind, payloads in SEEDS.items():
        assert payloads and all(judge(kind, p) == "ok" for p in payloads), kind
    assert valid_payloads() == SEEDS


@cases(1500)
@given(KINDS, st.binary(max_size=600))
def test_garbage_is_refused_or_accepted_never_a_crash(kind, payload):
    verdict = judge(kind, payload)
    assert verdict == "ok" or verdict.startswith(f"refused: {kind} ")


@cases(2500)
@given(KINDS, st.integers(0, 2**63 - 1))
def test_mutated_messages_are_refused_naming_what_or_accepted(kind, seed):
    rng = np.random.default_rng(seed)
    base = SEEDS[kind][int(rng.integers(len(SEEDS[kind])))]
    verdict = judge(kind, mutate(base, rng))
    assert verdict == "ok" or verdict.startswith(f"refused: {kind} ")


def test_oversize_and_other_versions_are_refused_by_name():
    big = b"\x00" * (M.MAX_SMALL_BYTES + 1)
    assert "oversize" in judge("ack", big)
    m = pb.Ack()
    m.ParseFromString(SEEDS["ack"][0])
    m.header.schema_version = M.SCHEMA_VERSION + 1
    assert "header.schema_version" in judge("ack", m.SerializeToString())


FLOATS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.sampled_from([0.0, 0.5, 1.0, 2.0, -1.0, 2.5]),
)
TRANSITION_FIELDS = ("net", "image", "target", "action", "k", "u", "v", "s", "header")


@st.composite
def transitions(draw):
    """A Transition from random field values: mostly near-valid, so the checks past parsing
    are reached."""
    h = M.Headers(run_id="fuzz", source_id="actor-0").next()
    if draw(st.booleans()):
        h.schema_version = draw(st.integers(0, 5))
    if draw(st.integers(0, 9)) == 0:
        h.run_id = draw(st.text(max_size=8))
    m = pb.Transition(header=h)
    m.net = draw(st.one_of(st.sampled_from(M.NETS), st.text(max_size=6)))
    side = draw(st.sampled_from([0, 8, 16, 32, 2000]))
    m.image.width = side
    m.image.height = draw(st.sampled_from([side, side + 1, 0]))
    px = draw(st.sampled_from([3, 4]))  # rgb8, or a bag's 32FC1 heights
    m.image.step = draw(st.sampled_from([px * side, px * side + 1]))
    m.image.encoding = draw(st.sampled_from(["rgb8", "32FC1", "bgr8", ""]))
    n = draw(st.sampled_from([px * side * m.image.height, 0, 7]))
    m.image.data = bytes(min(n, 1 << 16))
    m.target = draw(FLOATS)
    m.action.extend(draw(st.lists(FLOATS, max_size=3)))
    for key in ("k", "u", "v", "s"):
        setattr(m, key, draw(st.integers(0, 40)))
    return m.SerializeToString()


def accepted(kind: str, payload: bytes, fields) -> bool:
    """Whether the decoder of ``kind`` accepts ``payload``; a refusal must start with the
    message kind and name one of ``fields``."""
    verdict = judge(kind, payload)
    if verdict == "ok":
        return True
    assert verdict.startswith(f"refused: {kind} "), verdict
    assert any(f in verdict for f in fields), verdict
    return False


@cases(1500)
@given(transitions())
def test_transitions_from_random_fields_are_checked_field_by_field(payload):
    if not accepted("transition", payload, TRANSITION_FIELDS):
        return
    # What a decoder accepts is what the replay can store.
    _h, sample, _meta = M.decode_transition(payload)
    img = sample.fields["image"]
    assert img.shape[0] == img.shape[1] >= 16
    assert 0.0 <= float(sample.fields["target"]) <= 2.0
    if sample.net == "bag":  # heights in m, a (p_y, p_z, r_x), open or not
        assert img.dtype == np.float32 and img.ndim == 2 and 0 <= img.min() <= img.max() <= 3
        assert float(sample.fields["target"]) in (0.0, 1.0)
        a = sample.fields["a"]
        assert a.shape == (3,) and np.all(np.abs(a) <= 1.0)
        return
    assert img.dtype == np.uint8 and img.shape[2] == 3
    if sample.net == "blow":
        a = sample.fields["a"]
        assert a.shape == (2,) and np.all(np.abs(a) <= 1.0)
    else:
        assert sample.fields["u"] < img.shape[1] and sample.fields["v"] < img.shape[0]


@st.composite
def episode_ends(draw):
    m = pb.EpisodeEnd(header=M.Headers(run_id="fuzz", source_id="actor-0").next())
    m.episode = draw(st.integers(0, 10))
    m.complete = draw(st.booleans())
    m.coverage.extend(draw(st.lists(FLOATS, max_size=6)))
    m.blow_coverage.extend(draw(st.lists(FLOATS, max_size=4)))
    notes = draw(st.dictionaries(st.text(max_size=70), st.text(max_size=20), max_size=40))
    m.notes.update(notes)
    return m.SerializeToString()


@cases(800)
@given(episode_ends())
def test_episode_ends_from_random_fields(payload):
    if not accepted("episode end", payload, ("coverage", "notes", "note ")):
        return
    m = M.decode_episode_end(payload)
    assert all(math.isfinite(c) and 0.0 <= c <= 2.0 for c in [*m.coverage, *m.blow_coverage])
    assert len(m.notes) <= M.MAX_NOTES


@st.composite
def weights(draw):
    m = pb.Weights(header=M.Headers(run_id="fuzz", source_id="learner").next())
    for name in draw(st.lists(st.one_of(st.sampled_from(M.NETS), st.text(max_size=5)),
                              max_size=3)):  # fmt: skip
        m.nets[name] = b"x"
    if draw(st.booleans()):
        m.arch.width = draw(st.integers(0, 64))
        for name in draw(st.lists(st.sampled_from(M.NETS), max_size=4)):
            m.arch.images[name] = draw(st.sampled_from([0, 16, 64, 4096]))
    for name in draw(st.lists(st.sampled_from(M.NETS), max_size=2)):
        m.eps[name] = draw(FLOATS)
    return m.SerializeToString()


@cases(800)
@given(weights())
def test_weights_from_random_fields(payload):
    if not accepted("weights", payload, ("nets", "arch", "eps")):
        return
    m = M.decode_weights(payload)
    assert set(m.nets) <= set(M.NETS) and set(m.nets) <= set(m.arch.images)
    assert all(0.0 <= e <= 1.0 for e in m.eps.values())


@pytest.fixture(scope="module")
def learner(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    cfg = LearnerServiceConfig(
        run="fuzz-learner",  # not the messages' run: what the decoders accept, the learner
        runs_root=str(root),  # refuses by its sender check (it never reaches storage)
        learner=LearnerConfig(min_replay=2, grasp_batch=2, blow_batch=4, width=8, blocks=0),
    )
    lines: list[str] = []
    return LearnerService(cfg, log=lines.append), lines


@cases(400)
@given(st.sampled_from(["transition", "step view", "episode end"]), st.integers(0, 2**63 - 1))
def test_the_learner_counts_every_refusal_and_logs_its_reason(learner, kind, seed):
    svc, lines = learner
    rng = np.random.default_rng(seed)
    payload = mutate(SEEDS[kind][int(rng.integers(len(SEEDS[kind])))], rng)
    key, handler = {
        "transition": (keys.transitions(svc.run_id, "actor-0"), svc.on_transition),
        "step view": (keys.views(svc.run_id, "actor-0"), svc.on_view),
        "episode end": (keys.episodes(svc.run_id, "actor-0"), svc.on_episode_end),
    }[kind]
    before = svc.counts["rejected"]
    verdict = judge(kind, payload)
    handler(key, payload)  # nothing escapes the real handler
    assert svc.counts["rejected"] == before + 1
    if verdict != "ok":
        assert lines[-1] == f"learner: rejected {kind} on {key}: {verdict[len('refused: ') :]}"
    else:  # accepted by the decoder, refused as another run's
        assert lines[-1].startswith(f"learner: rejected {kind} on {key}: run_id = ")


def test_the_benchmark_reports_verdicts_and_no_crash():
    r = run_fuzz_bench(FuzzBenchConfig(cases=300, seed=3), progress=False)
    assert r["crashed"] == 0 and set(r["decoders"]) == set(DECODERS)
    for d in r["decoders"].values():
        assert d["ok"] + d["refused"] == 300 and d["refused"] > 0 and d["cases_per_s"] > 0
    assert "0 crashes" in format_report(r)
    # The same seed replays the same campaign.
    again = run_fuzz_bench(FuzzBenchConfig(cases=300, seed=3), progress=False)
    assert {k: (d["ok"], d["refused"]) for k, d in again["decoders"].items()} == {
        k: (d["ok"], d["refused"]) for k, d in r["decoders"].items()
    }


@pytest.fixture(scope="module")
def follower():
    from shared.transport.follower import WeightsFollower
    from shared.transport.session import free_port, open_session

    session = open_session(listen=[f"tcp/127.0.0.1:{free_port()}"])
    lines: list[str] = []
    arch = {"width": 8, "blocks": 1, "images": {"grasp": 64, "blow": 64}}
    f = WeightsFollower(session, "fuzz", "dextairity", "both", arch, log=lines.append)
    yield f, lines
    session.close()


@cases(600)
@given(st.one_of(weights(), st.integers(0, 2**63 - 1)))
def test_a_follower_ignores_and_counts_every_bad_weights_message(follower, case):
    """The actors' side: the weights follower (the real one, on a real Zenoh session) takes
    what the decoder accepts for its method and architecture, and counts everything else."""
    f, lines = follower
    if isinstance(case, int):
        rng = np.random.default_rng(case)
        case = mutate(SEEDS["weights"][0], rng)
    before, version = f.ignored, f.version
    verdict = judge("weights", case)
    f.offer(case)  # nothing escapes
    if verdict != "ok":
        assert f.ignored == before + 1 and lines[-1] == f"weights: ignored: {verdict[9:]}"
    m = pb.Weights()
    if verdict == "ok":
        m.ParseFromString(case)
    if verdict == "ok" and (m.method, m.stage) != ("dextairity", "both"):
        assert f.ignored == before + 1
    assert f.version == version  # offering never loads: load_into does, on the actor's turn


def test_a_sender_counts_every_bad_ack_that_arrives_over_zenoh(tmp_path):
    """The actors' side: acks put on the sender's key over a real Zenoh session; every one the
    decoder refuses is counted and logged, and none acknowledges an episode."""
    import time

    from shared.transport.sender import EpisodeSender
    from shared.transport.session import free_port, open_session

    session = open_session(listen=[f"tcp/127.0.0.1:{free_port()}"])
    lines: list[str] = []
    try:
        sender = EpisodeSender(session, "fuzz", "actor-0", tmp_path / "outbox", log=lines.append)
        rng = np.random.default_rng(7)
        payloads = [mutate(SEEDS["ack"][0], rng) for _ in range(300)]
        refused = sum(judge("ack", p) != "ok" for p in payloads)
        assert 200 < refused < 300
        for p in payloads:
            session.put(keys.acks("fuzz", "actor-0"), p)
        deadline = time.monotonic() + 20.0
        while sender.stats["rejected_acks"] < refused and time.monotonic() < deadline:
            time.sleep(0.05)
        assert sender.stats["rejected_acks"] == refused
        assert sender.stats["acked"] == 0  # nothing was waiting for an ack
        assert sum(line.startswith("actor-0: ignored ack: ack ") for line in lines) == refused
    finally:
        session.close()
