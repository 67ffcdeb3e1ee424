"""Fuzzing every message decoder: garbage, mutated valid messages and messages built from
random field values must each be accepted whole or refused with a ValueError that names what
was wrong; nothing else may escape a decoder, and none may take long.

Usage::

    verdict = judge("transition", payload)    # "ok" or "refused: transition image ..."
    report = run_fuzz_bench(cases=20_000)     # `dextairity bench fuzz`: a longer random run

The property-based tests (tests/unit/test_fuzz.py, hypothesis) drive ``judge`` with thousands
of cases; this module's benchmark runs a longer seeded random campaign over the same
decoders and mutation operators (``MUTATIONS``) and reports cases per second, verdicts and
the slowest case.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from shared.options import opt
from shared.schema import messages as M

DECODERS: dict[str, Callable[[bytes], object]] = {
    "transition": M.decode_transition,
    "step view": M.decode_view,
    "episode end": M.decode_episode_end,
    "ack": M.decode_ack,
    "weights": M.decode_weights,
    "metrics": M.decode_metrics,
    "run end": M.decode_run_end,
}
"""Every decoder a service runs on what arrives from the network, by the name its errors
start with."""


class DecoderCrash(AssertionError):
    """A decoder let something other than ValueError escape (a bug to fix in the decoder)."""


def judge(kind: str, payload: bytes) -> str:
    """ "ok" when the decoder accepts ``payload``, "refused: <its message>" when it raises
    ValueError; DecoderCrash for anything else."""
    try:
        DECODERS[kind](payload)
    except ValueError as e:
        return f"refused: {e}"
    except Exception as e:  # what the fuzzer is looking for
        raise DecoderCrash(f"{kind} decoder raised {type(e).__name__}: {e}") from e
    return "ok"


def _learner_header():
    hdr = M.Headers(run_id="fuzz", source_id="learner").next()
    hdr.time_ns = 1_765_000_000_000_000_000
    return hdr


def valid_payloads() -> dict[str, list[bytes]]:
    """A few valid messages of each kind (the seeds the mutations start from), the same bytes
    on every call (fixed header times), so that a seed replays the same campaign."""
    headers = M.Headers(run_id="fuzz", source_id="actor-0")

    class _Fixed:
        @staticmethod
        def next():
            hdr = headers.next()
            hdr.time_ns = 1_765_000_000_000_000_000 + 1_000_000 * hdr.seq
            return hdr

    h = _Fixed
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (32, 32, 3), np.uint8)
    grasp = M.Sample("grasp", {"image": img, "target": 0.4, "k": 3, "u": 5, "v": 7})
    blow = M.Sample("blow", {"image": img, "target": 0.7, "a": np.array([0.5, -0.25])})
    fling = M.Sample("fling", {"image": img, "target": 0.2, "k": 11, "u": 1, "v": 2, "s": 7})
    heights = rng.uniform(0.0, 0.8, (32, 32)).astype(np.float32)
    bag = M.Sample("bag", {"image": heights, "target": 1.0, "a": np.array([0.5, -0.25, 0.1])})
    arch = {"width": 8, "blocks": 1, "images": {"grasp": 64, "blow": 64}}
    return {
        "transition": [
            M.encode_transition(h.next(), s, episode=3, step=i, weights_version=2)
            for i, s in enumerate((grasp, blow, fling, bag))
        ],
        "step view": [
            M.encode_view(
                h.next(),
                image_jpeg=b"\xff\xd8jpeg",
                value_png=b"\x89PNG",
                kind="grasp",
                policy="learned",
                episode=3,
                index=0,
                pixel=[4.0, 5.0],
                angle=0.5,
                candidates=[0.1, 0.2, 0.3, 0.4],
                scores=[0.5, 0.6],
                coverage_before=0.3,
                coverage_after=0.5,
                blow=-1,
            ),
            M.encode_view(
                h.next(),
                image_jpeg=b"\xff\xd8jpeg",
                kind="blow",
                policy="explore",
                episode=3,
                index=1,
                blow=2,
                blow_action=[0.1, -0.2],
                coverage_before=0.5,
                coverage_after=0.6,
            ),
            M.encode_view(
                h.next(),
                image_jpeg=b"\xff\xd8jpeg",
                side_jpeg=b"\xff\xd8side",
                kind="bag-blow",
                policy="learned",
                episode=4,
                index=0,
                blow=0,
                blow_action=[0.1, -0.2, 0.3],
                candidates=[0.1, -0.2, 0.3, 0.0, 0.5, -0.5],
                scores=[1.5, -0.5],
                areas=[0.04, 0.05, 0.06],
                threshold=0.053,
                coverage_before=0.5,
                coverage_after=0.94,
            ),
        ],
        "episode end": [
            M.encode_episode_end(
                h.next(),
                episode=3,
                complete=True,
                coverage=[0.3, 0.5, 0.6],
                blow_coverage=[0.4, 0.5],
                notes={"operator": "ada"},
            ),
        ],
        "ack": [M.encode_ack(h.next(), "actor-0", 3)],
        "run end": [M.encode_run_end(_learner_header(), 64, "stored 64 of 64 episodes")],
        "weights": [
            M.encode_weights(
                h.next(),
                5,
                {"grasp": b"g" * 64, "blow": b"b" * 32},
                method="dextairity",
                stage="both",
                episodes=9,
                arch=arch,
                eps={"grasp": 0.1, "blow": 0.2},
            ),
        ],
        "metrics": [
            M.encode_metrics(
                h.next(), episodes=4, replay_sizes={"grasp": 10}, losses={"grasp": 0.1}
            )
        ],
    }


def _flip(p: bytearray, rng) -> bytearray:
    for _ in range(int(rng.integers(1, 9))):
        if p:
            p[int(rng.integers(len(p)))] ^= 1 << int(rng.integers(8))
    return p


def _byte(p: bytearray, rng) -> bytearray:
    if p:
        p[int(rng.integers(len(p)))] = int(rng.integers(256))
    return p


def _truncate(p: bytearray, rng) -> bytearray:
    return p[: int(rng.integers(len(p) + 1))]


def _insert(p: bytearray, rng) -> bytearray:
    i = int(rng.integers(len(p) + 1))
    return p[:i] + bytearray(rng.integers(0, 256, int(rng.integers(1, 17)), np.uint8)) + p[i:]


def _delete(p: bytearray, rng) -> bytearray:
    if not p:
        return p
    i = int(rng.integers(len(p)))
    return p[:i] + p[i + int(rng.integers(1, 17)) :]


def _duplicate(p: bytearray, rng) -> bytearray:
    """Repeat a span: protobuf merges repeated fields and keeps the last scalar."""
    if not p:
        return p
    i = int(rng.integers(len(p)))
    j = min(len(p), i + int(rng.integers(1, 65)))
    return p[:j] + p[i:j] + p[j:]


def _garbage(p: bytearray, rng) -> bytearray:
    return bytearray(rng.integers(0, 256, int(rng.integers(0, 257)), np.uint8))


MUTATIONS = {
    "flip": _flip,
    "byte": _byte,
    "truncate": _truncate,
    "insert": _insert,
    "delete": _delete,
    "duplicate": _duplicate,
    "garbage": _garbage,
}
"""Mutation operators on a valid message's bytes (composed 1-3 at a time by the benchmark)."""


def mutate(payload: bytes, rng) -> bytes:
    p = bytearray(payload)
    names = list(MUTATIONS)
    for _ in range(int(rng.integers(1, 4))):
        p = MUTATIONS[names[int(rng.integers(len(names)))]](p, rng)
    return bytes(p)


@dataclass(frozen=True)
class FuzzBenchConfig:
    cases: int = opt(20_000)
    """Fuzzed messages per decoder."""
    seed: int = opt(0)
    """The campaign's random seed (the same seed replays the same cases)."""


def run_fuzz_bench(cfg: FuzzBenchConfig | None = None, progress: bool = True) -> dict:
    from tqdm import tqdm

    cfg = cfg or FuzzBenchConfig()
    rng = np.random.default_rng(cfg.seed)
    seeds = valid_payloads()
    out: dict[str, dict] = {}
    bar = tqdm(total=cfg.cases * len(DECODERS), desc="bench fuzz", disable=not progress)
    for kind in DECODERS:
        counts = {"ok": 0, "refused": 0, "crashed": 0}
        reasons: dict[str, int] = {}
        crashes: list[str] = []
        slowest = 0.0
        t0 = time.perf_counter()
        for _ in range(cfg.cases):
            base = seeds[kind][int(rng.integers(len(seeds[kind])))]
            payload = mutate(base, rng)
            c0 = time.perf_counter()
            try:
                verdict = judge(kind, payload)
            except DecoderCrash as e:
                counts["crashed"] += 1
                if len(crashes) < 5:
                    crashes.append(f"{e} (payload {payload[:64].hex()}...)")
                verdict = "crashed"
            slowest = max(slowest, time.perf_counter() - c0)
            if verdict.startswith("refused"):
                counts["refused"] += 1
                # What the refusals name: the message's first words after the kind.
                words = verdict.split(":", 1)[1].strip().split(" = ")[0].split(" (")[0]
                reasons[words[:60]] = reasons.get(words[:60], 0) + 1
            elif verdict == "ok":
                counts["ok"] += 1
            bar.update(1)
        wall = time.perf_counter() - t0
        out[kind] = {
            **counts,
            "cases_per_s": cfg.cases / wall if wall else 0.0,
            "slowest_case_ms": 1e3 * slowest,
            "top_refusals": dict(sorted(reasons.items(), key=lambda kv: -kv[1])[:8]),
            "crashes": crashes,
        }
    bar.close()
    return {
        "cases_per_decoder": cfg.cases,
        "seed": cfg.seed,
        "decoders": out,
        "crashed": sum(d["crashed"] for d in out.values()),
    }


def format_report(r: dict) -> str:
    lines = [
        f"fuzzed {r['cases_per_decoder']:,} mutated messages per decoder (seed {r['seed']}): "
        f"{r['crashed']} crashes"
    ]
    for kind, d in r["decoders"].items():
        lines.append(
            f"  {kind:12s} ok {d['ok']:6d}  refused {d['refused']:6d}  crashed {d['crashed']}  "
            f"{d['cases_per_s']:8.0f} cases/s  slowest {d['slowest_case_ms']:.2f} ms"
        )
        for why, n in list(d["top_refusals"].items())[:3]:
            lines.append(f"      {n:6d} x {why}")
        lines += [f"      CRASH {c}" for c in d["crashes"]]
    return "\n".join(lines)
