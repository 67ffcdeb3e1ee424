"""The learning core: networks, decoding, replay, schedules, losses, checkpoints."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from shared.envs.cell import Cell
from shared.envs.contract import Grasp, Observation
from shared.learning.learner import Learner, LearnerConfig, load_weights, predict
from shared.learning.replay import Replay
from shared.learning.schedule import BLOW_HORIZON, GRASP_HORIZON, epsilon
from shared.policies.learned import decode_grasp, make_nets
from shared.policies.nets import BlowNet, FlingNet, GraspNet, PickPlaceNet, rotate
from shared.schema.messages import Sample
from shared.sim.render import Cameras
from tests.support.scripted import ScriptedCloth, synthetic_frames


# ------------------------------------------------------------------------------ networks
def test_value_map_shapes() -> None:
    with torch.no_grad():
        assert GraspNet(width=8, blocks=1)(torch.rand(2, 3, 64, 64)).shape == (2, 8, 64, 64)
        assert FlingNet(width=8, blocks=0)(torch.rand(1, 3, 64, 64)).shape == (1, 12, 8, 64, 64)
        assert PickPlaceNet(width=8, blocks=0)(torch.rand(1, 3, 32, 32)).shape == (1, 8, 32, 32)
        assert BlowNet(image=32)(torch.rand(1, 3, 32, 32), torch.rand(64, 2)).shape == (64,)
        assert BlowNet(image=32)(torch.rand(5, 3, 32, 32), torch.rand(5, 2)).shape == (5,)


def test_rotating_the_image_rotates_the_value_map() -> None:
    torch.manual_seed(0)
    net = GraspNet(width=8, blocks=1)
    x = torch.rand(1, 3, 64, 64)
    x90 = torch.rot90(x, -1, dims=(2, 3))  # content turned by +90 deg in the (u, v) frame
    assert torch.allclose(rotate(x, torch.tensor([math.pi / 2])), x90, atol=1e-5)
    with torch.no_grad():
        v, v90 = net(x)[0], net(x90)[0]
    # 90 deg = 4 of the 8 rotations over [0, pi): rotation k of the turned image is
    # rotation k - 4 of the original, turned.
    for k in range(4, 8):
        want = torch.rot90(v[k - 4], -1, dims=(0, 1))
        assert torch.allclose(v90[k], want, atol=1e-4), k
    # ... and not some other rotation's map (the test can fail).
    assert not torch.allclose(v90[5], torch.rot90(v[0], -1, dims=(0, 1)), atol=1e-3)


def test_value_at_equals_the_full_map_at_that_rotation_and_pixel() -> None:
    torch.manual_seed(1)
    net = GraspNet(width=8, blocks=0)
    x = torch.rand(3, 3, 32, 32)
    k, u, v = torch.tensor([0, 3, 7]), torch.tensor([5, 16, 30]), torch.tensor([9, 2, 20])
    with torch.no_grad():
        full = net(x)
        got = net.value_at(x, k, u, v)[:, 0]
    want = full[torch.arange(3), k, v, u]
    assert torch.allclose(got, want, atol=1e-5)


# ------------------------------------------------------------------------------ decoding
def _rect_obs(cams: Cameras, x0: float, x1: float, y0: float, y1: float) -> Observation:
    r = cams.config.resolution
    vv, uu = np.mgrid[0:r, 0:r]
    xy = cams.top_pixel_to_world(np.stack([uu, vv], axis=-1))
    mask = (xy[..., 0] >= x0) & (xy[..., 0] <= x1) & (xy[..., 1] >= y0) & (xy[..., 1] <= y1)
    depth = np.where(mask, cams.config.camera_height - 0.01, cams.config.camera_height)
    return Observation(np.zeros((r, r, 3), np.uint8), depth, mask, 0.0)


def _seeing(obs: Observation, cell: Cell) -> ScriptedCloth:
    """A cell whose top camera sees ``obs`` (its checks read it, as the simulated cell's do)."""
    env = ScriptedCloth([obs], cell=cell)
    env.reset(0)
    return env


def test_decoding_skips_off_cloth_and_unreachable_candidates() -> None:
    cell = Cell()
    cams = ScriptedCloth([]).cams
    obs = _rect_obs(cams, -0.3, 0.3, -0.2, 0.1)
    env = _seeing(obs, cell)
    angles = np.arange(8) * math.pi / 8
    values = np.zeros((8, 256, 256), np.float32)
    off = cams.world_to_top_pixel([0.0, 0.4]).astype(int)  # off the cloth: masked
    values[0, off[1], off[0]] = 10.0
    # Angle pi/2 (k = 4): the line crosses the cloth along y: a 0.3 m grasp, reachable.
    on = cams.world_to_top_pixel([0.05, -0.05]).astype(int)
    values[4, on[1], on[0]] = 5.0
    d = decode_grasp(values, obs, env, angles)
    assert d is not None
    assert d.record == {"k": 4, "u": int(on[0]), "v": int(on[1])}
    assert d.action == Grasp((float(on[0]), float(on[1])), float(angles[4]))
    # A strip along x: the best candidate grasps across it at x = 0.45 m, where both points
    # are beyond the left arm; the next one grasps along it and is reachable.
    strip = _rect_obs(cams, -0.3, 0.5, -0.1, 0.1)
    values = np.zeros((8, 256, 256), np.float32)
    across = cams.world_to_top_pixel([0.45, 0.0]).astype(int)
    along = cams.world_to_top_pixel([0.0, 0.0]).astype(int)
    values[4, across[1], across[0]] = 5.0
    values[0, along[1], along[0]] = 1.0
    assert cell.check_grasp(np.array([0.45, -0.1, 0.01]), np.array([0.45, 0.1, 0.01]))
    d = decode_grasp(values, strip, _seeing(strip, cell), angles)
    assert d is not None and d.record == {"k": 0, "u": int(along[0]), "v": int(along[1])}
    # Nothing on the cloth at all: no decision.
    empty = Observation(strip.rgb, strip.depth, np.zeros_like(strip.mask), 0.0)
    assert decode_grasp(values, empty, _seeing(empty, cell), angles) is None
    cell.close()


# ------------------------------------------------------------------------------ replay
def test_replay_is_fifo_and_wraps_around() -> None:
    rb = Replay({"x": ((2,), np.float32), "i": ((), np.int64)}, capacity=4)
    for i in range(6):
        rb.add(x=np.array([i, -i], np.float32), i=i)
    assert len(rb) == 4 and rb.added == 6
    np.testing.assert_array_equal(rb.state()["i"], [2, 3, 4, 5])  # the two oldest are gone
    batch = rb.sample(1000, np.random.default_rng(0))
    assert set(batch["i"].tolist()) == {2, 3, 4, 5}
    np.testing.assert_array_equal(batch["x"][:, 0], batch["i"])  # rows stay together
    # Restored from its state, the buffer draws the same entries from the same generator.
    rb2 = Replay({"x": ((2,), np.float32), "i": ((), np.int64)}, capacity=4)
    rb2.load_state(rb.state(), rb.added)
    a = rb.sample(50, np.random.default_rng(3))["i"]
    b = rb2.sample(50, np.random.default_rng(3))["i"]
    np.testing.assert_array_equal(a, b)
    rb2.add(x=np.zeros(2, np.float32), i=6)
    np.testing.assert_array_equal(rb2.state()["i"], [3, 4, 5, 6])


def test_replay_rejects_bad_entries() -> None:
    rb = Replay({"image": ((4, 4, 3), np.uint8), "target": ((), np.float32)}, capacity=2)
    with pytest.raises(ValueError, match="'image' has shape"):
        rb.add(image=np.zeros((4, 4), np.uint8), target=0.5)
    with pytest.raises(ValueError, match="expected exactly"):
        rb.add(image=np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(ValueError, match=r"'target' = .*finite"):
        rb.add(image=np.zeros((4, 4, 3), np.uint8), target=np.float32("nan"))
    assert rb.nbytes == 2 * (48 + 4)


def test_schedules_follow_the_paper() -> None:
    assert epsilon(0, GRASP_HORIZON) == 1.0
    assert epsilon(32 * 50, GRASP_HORIZON) == pytest.approx(0.5)
    assert epsilon(32 * 25, BLOW_HORIZON) == pytest.approx(0.5)
    assert epsilon(32 * 95, GRASP_HORIZON) == pytest.approx(0.1)
    assert epsilon(32 * 1000, BLOW_HORIZON) == 0.1
    with pytest.raises(ValueError, match="episodes = -1"):
        epsilon(-1, 10)


# ------------------------------------------------------------------------------ learning
def _small_config(**kw) -> LearnerConfig:
    base = dict(
        method="dextairity",
        stage="both",
        capacity=64,
        grasp_batch=8,
        blow_batch=16,
        min_replay=4,
        width=8,
        blocks=0,
        lr=1e-3,
    )
    return LearnerConfig(**(base | kw))


def _fill(learner: Learner, n: int, seed: int = 0) -> None:
    """Synthetic data with a learnable rule: grasp value = 1 on a bright square of the image,
    0 off it; blow value = how close the action's p_x is to 0.5."""
    rng = np.random.default_rng(seed)
    g = learner.nets["grasp"].config.image
    b = learner.nets["blow"].image
    for _ in range(n):
        img = np.zeros((g, g, 3), np.uint8)
        u0, v0 = rng.integers(0, g // 2, 2)
        img[v0 : v0 + g // 2, u0 : u0 + g // 2] = 200
        u, v = rng.integers(g, size=2)
        learner.insert(
            Sample(
                "grasp",
                {
                    "image": img,
                    "k": np.int64(rng.integers(8)),
                    "u": np.int64(u),
                    "v": np.int64(v),
                    "target": np.float32(img[v, u, 0] > 0),
                },
            )
        )
        a = rng.uniform(-1, 1, 2).astype(np.float32)
        learner.insert(
            Sample(
                "blow",
                {
                    "image": rng.integers(0, 255, (b, b, 3), dtype=np.uint8),
                    "a": a,
                    "target": np.float32(1.0 - abs(a[0] - 0.5)),
                },
            )
        )


def _mse(learner: Learner, name: str) -> float:
    batch = learner.replays[name].state()
    with torch.no_grad():
        p = predict(name, learner.nets[name], batch)
    return float(((p - torch.from_numpy(batch["target"])) ** 2).mean())


def test_loss_falls_on_a_fixed_dataset() -> None:
    learner = Learner(_small_config())
    _fill(learner, 64)
    before = {n: _mse(learner, n) for n in ("grasp", "blow")}
    for _ in range(30):  # 0.06 and 0.04 of the loss after 25 (measured): well under 0.3
        learner.update("grasp")
        learner.update("blow")
    after = {n: _mse(learner, n) for n in ("grasp", "blow")}
    for n in before:
        assert after[n] < 0.3 * before[n], (n, before[n], after[n])


def test_updates_keep_pace_with_episodes() -> None:
    learner = Learner(_small_config(updates_per_episode=2.0, min_replay=8))
    _fill(learner, 3)
    learner.end_episode()
    assert learner.due("grasp") == 0  # 3 < min_replay
    _fill(learner, 6, seed=1)
    learner.end_episode()  # 9 entries: this episode's updates are due
    assert learner.due("grasp") == 2 and learner.due("blow") == 2
    v0 = learner.version
    out = learner.train_due()
    assert [len(out[n]) for n in ("grasp", "blow")] == [2, 2]
    assert learner.due("grasp") == 0 and learner.version == v0 + 1
    learner.end_episode()
    learner.end_episode()
    assert learner.due("blow") == 4
    out = learner.train_due(limit=3)  # a few now, the rest stay due
    assert [len(out[n]) for n in ("grasp", "blow")] == [3, 3]
    assert learner.due("grasp") == learner.due("blow") == 1


def _params(nets) -> dict[str, torch.Tensor]:
    return {f"{n}.{k}": v.clone() for n, net in nets.items() for k, v in net.state_dict().items()}


def test_resume_from_checkpoint_equals_an_uninterrupted_run(tmp_path) -> None:
    straight = Learner(_small_config(seed=5))
    _fill(straight, 40)
    for _ in range(6):
        straight.update("grasp")
        straight.update("blow")

    half = Learner(_small_config(seed=5))
    _fill(half, 40)
    for _ in range(3):
        half.update("grasp")
        half.update("blow")
    half.save(tmp_path / "ck")
    resumed = Learner.load(tmp_path / "ck")
    for _ in range(3):
        resumed.update("grasp")
        resumed.update("blow")
    a, b = _params(straight.nets), _params(resumed.nets)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert resumed.updates == straight.updates
    # The comparison can fail: three more updates do change the weights.
    assert not torch.equal(_params(half.nets)["blow.head.5.weight"], a["blow.head.5.weight"])


def test_weights_move_to_an_actor_by_bytes() -> None:
    learner = Learner(_small_config())
    actor = make_nets("dextairity", 8, 0)
    _, blobs = learner.weights()
    assert set(blobs) == {"grasp", "blow"} and all(isinstance(b, bytes) for b in blobs.values())
    load_weights(actor, blobs)
    for k, v in _params(learner.nets).items():
        assert torch.equal(v, _params(actor)[k])
    bigger = make_nets("dextairity", 16, 0)
    with pytest.raises(ValueError, match=r"has shape .* expected"):
        load_weights(bigger, blobs)


def test_corrupted_or_mismatched_checkpoints_are_rejected(tmp_path) -> None:
    learner = Learner(_small_config())
    _fill(learner, 5)
    ck = learner.save(tmp_path / "ck")
    assert sorted(p.name for p in ck.iterdir()) == [
        "nets.safetensors",
        "optim.safetensors",
        "replay.safetensors",
        "state.json",
    ]
    # A flipped byte in the replay file.
    data = bytearray((ck / "replay.safetensors").read_bytes())
    data[-10] ^= 0xFF
    (ck / "replay.safetensors").write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"replay.safetensors is corrupted"):
        Learner.load(ck)
    learner.save(ck)
    (ck / "optim.safetensors").unlink()
    with pytest.raises(ValueError, match=r"optim.safetensors is missing"):
        Learner.load(ck)
    learner.save(ck)
    with pytest.raises(ValueError, match="stage = 'both': expected 'blow'"):
        Learner.load(ck, expect=_small_config(stage="blow"))
    state = json.loads((ck / "state.json").read_text())
    state["format"] = 99
    (ck / "state.json").write_text(json.dumps(state))
    with pytest.raises(ValueError, match="format = 99"):
        Learner.load(ck)
    (ck / "state.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"state.json is corrupted"):
        Learner.load(ck)
    with pytest.raises(ValueError, match=r"no state.json"):
        Learner.load(tmp_path / "nothing")
    # Networks of another size.
    learner.save(ck)
    state = json.loads((ck / "state.json").read_text())
    state["config"]["width"] = 16
    (ck / "state.json").write_text(json.dumps(state))
    with pytest.raises(ValueError, match=r"network 'grasp': tensor .* has shape"):
        Learner.load(ck)


def test_a_stage_can_start_from_another_runs_networks(tmp_path) -> None:
    """The paper's stage 3: the grasp of one run, the blow of another (--init, --init-blow)."""
    a, b = Learner(_small_config(seed=1)), Learner(_small_config(seed=2, stage="blow"))
    a.save(tmp_path / "a")
    b.save(tmp_path / "b")
    c = Learner(_small_config(seed=3))
    Learner.load_nets(c.nets, tmp_path / "a")
    Learner.load_nets(c.nets, tmp_path / "b", only=("blow",))
    got, pa, pb = _params(c.nets), _params(a.nets), _params(b.nets)
    assert all(torch.equal(got[k], pa[k]) for k in got if k.startswith("grasp."))
    assert all(torch.equal(got[k], pb[k]) for k in got if k.startswith("blow."))
    assert not torch.equal(pa["blow.head.5.weight"], pb["blow.head.5.weight"])


def test_each_network_has_its_own_exploration_schedule() -> None:
    """A run continuing a trained grasp with a new blow network: the grasp goes on from 2,400
    episodes, the blow explores from the start on a shorter horizon; the rates travel with
    the weights."""
    from shared.schema.messages import Headers, decode_weights, encode_weights

    lc = LearnerConfig(method="dextairity", stage="both", blow_horizon=20, width=8, blocks=0)
    learner = Learner(lc)
    learner.extra |= {"explore_from": 2400, "blow_explore_from": 0}
    assert learner.eps() == {"grasp": pytest.approx(0.25), "blow": 1.0}
    learner.episodes = 320  # ten epochs later
    assert learner.eps() == {"grasp": pytest.approx(0.15), "blow": pytest.approx(0.5)}
    w = decode_weights(encode_weights(Headers("r", "learner").next(), 1, {"blow": b""},
                                      "dextairity", "both", 0,
                                      {"width": 8, "blocks": 0, "images": {"blow": 128}},
                                      learner.eps()))  # fmt: skip
    assert dict(w.eps) == learner.eps()
    # A learner without offsets keeps the paper's one schedule for all.
    plain = Learner(LearnerConfig(width=8, blocks=0))
    plain.episodes = 640
    assert plain.eps() == {"grasp": pytest.approx(0.8), "blow": pytest.approx(0.6)}


class _PeakedBlow(torch.nn.Module):
    """A stand-in blow network with a known value: highest at (p_x, r_z) = peak."""

    image = 128

    def __init__(self, peak: tuple[float, float]) -> None:
        super().__init__()
        self.peak = torch.tensor(peak)
        self.calls: list[torch.Tensor] = []

    def forward(self, image: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        assert image.shape == (1, 3, 128, 128)
        self.calls.append(a.clone())
        return 1.0 - ((a - self.peak) ** 2).sum(-1)


def test_the_greedy_blow_is_the_argmax_over_the_candidates_it_scored() -> None:
    from shared.policies.learned import BLOW_CANDIDATES, LearnedPolicy

    env = ScriptedCloth(synthetic_frames(2))
    obs = env.reset(seed=0)
    for peak in ((0.6, -0.4), (-0.9, 0.8)):
        net = _PeakedBlow(peak)
        policy = LearnedPolicy("dextairity", {"grasp": None, "blow": net}, stage="both")
        d = policy.blow(env, obs, np.random.default_rng(3))
        (cand,) = net.calls  # one batch: every candidate scored against one image
        assert cand.shape == (BLOW_CANDIDATES, 2)
        np.testing.assert_allclose(d.info["candidates"], cand.numpy())
        best = int(torch.argmin(((cand - torch.tensor(peak)) ** 2).sum(-1)))  # the true best
        np.testing.assert_allclose(d.record["a"], cand[best].numpy())
        assert d.info["predicted"] == pytest.approx(float(d.info["scores"].max()))
        assert env.action_spec().blow_normalised(d.action) == pytest.approx(
            tuple(cand[best].tolist()), abs=1e-6
        )
    # Exploring, the blow is a candidate too, and no score is claimed for it.
    policy = LearnedPolicy("dextairity", {"grasp": None, "blow": net}, eps={"blow": 1.0})
    d = policy.blow(env, obs, np.random.default_rng(3))
    assert d.info == {"policy": "explore"} and np.all(np.abs(d.record["a"]) <= 1.0)


def test_blow_stats_see_whether_the_action_explains_the_gain() -> None:
    """Synthetic blow steps: a gain that peaks at r_z = 0 is explained by the action (high
    r2_action, the middle quarters of r_z best); a gain that is noise is not."""
    from shared.evaluation.blow_stats import blow_stats

    rng = np.random.default_rng(0)
    n = 400
    b = np.repeat(np.arange(2), n // 2)
    px, rz = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    before = rng.uniform(0.3, 0.6, n)
    noise = rng.normal(0, 0.01, n)
    peaked = before + np.where(b == 0, 0.2 - 0.2 * rz**2, 0.0) + noise
    greedy = (rng.random(n) < 0.25).astype(float)
    st = blow_stats(np.stack([b, px, rz, before, peaked, greedy], 1))
    assert st["blow_steps"] == n and st["greedy"] == int(greedy.sum())
    first, second = st["per_blow"]
    assert first["n"] == second["n"] == n // 2
    assert first["r2_action"] > 0.8 and second["r2_action"] < 0.1
    q = [x["gain"] for x in first["binned"]["r_z"]]
    assert min(q[1], q[2]) > max(q[0], q[3])
    assert first["gain_mean"] == pytest.approx(np.mean(peaked[b == 0] - before[b == 0]))
    assert first["best_bin_over_mean"] > 0.03


def test_the_bag_network_learns_by_cross_entropy_and_held_out_samples_are_never_trained_on(
    tmp_path,
) -> None:
    """Stage bag: a logit of the bag opening, trained by binary cross-entropy; with
    validation_every the held-out episodes' samples go to their own replay, the loss on them
    is taken without a gradient, and both survive a checkpoint."""
    cfg = LearnerConfig(stage="bag", min_replay=4, blow_batch=8, lr=1e-3, validation_every=11)
    learner = Learner(cfg)
    assert set(learner.nets) == {"bag"} and set(learner.held) == {"bag"}
    held = [e for e in range(40) if learner.held_out("actor-0", e)]
    assert 1 <= len(held) <= 10 and held == [e for e in range(40)
                                             if learner.held_out("actor-0", e)]  # fmt: skip
    rng = np.random.default_rng(0)

    def sample(opened: bool) -> Sample:  # the label readable from the image: high = open
        h = rng.uniform(0.0, 0.2, (64, 64)).astype(np.float32) + (0.6 if opened else 0.0)
        a = rng.uniform(-1, 1, 3).astype(np.float32)
        return Sample("bag", {"image": h, "a": a, "target": np.float32(opened)})

    for e in range(40):
        for _ in range(4):
            learner.insert(sample(bool(rng.integers(2))), learner.held_out("actor-0", e))
        learner.end_episode()
    assert len(learner.held["bag"]) == 4 * len(held)
    assert len(learner.replays["bag"]) == 4 * (40 - len(held))
    before = learner.validate()["bag"]
    assert abs(before - math.log(2)) < 0.2  # an untrained logit: about chance
    params = [p.detach().clone() for p in learner.nets["bag"].parameters()]
    learner.validate()  # no gradient step
    assert all(
        torch.equal(p, q) for p, q in zip(params, learner.nets["bag"].parameters(), strict=True)
    )
    for _ in range(30):
        learner.update("bag")
    after = learner.validate()["bag"]
    assert after < 0.5 * before  # it learned what generalises to the held-out samples
    learner.save(tmp_path / "ck")
    again = Learner.load(tmp_path / "ck")
    assert len(again.held["bag"]) == len(learner.held["bag"])
    assert again.validate()["bag"] == pytest.approx(after, rel=1e-5)
    with pytest.raises(ValueError, match="validation_every = 0"):
        Learner(LearnerConfig(stage="bag")).insert(sample(True), held_out=True)
