"""Training with actor and learner in one process: real episodes, real checkpoints, resume,
and the CLI from training to evaluation."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import safetensors.torch
import torch

from services.learner.inprocess import TrainConfig, train_in_process
from shared.envs.config import EnvConfig
from shared.envs.contract import Blow, Fling, Grasp
from shared.envs.episode import run_episode
from shared.envs.unfold import UnfoldEnv
from shared.learning.learner import Learner, LearnerConfig
from shared.policies.learned import image_tensor
from shared.seeds import VALIDATION

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SMALL = EnvConfig(task="normal-rect", resolution=16)
V0 = VALIDATION.start


def _cfg(run: Path, episodes: int, stage: str = "both") -> TrainConfig:
    return TrainConfig(
        learner=LearnerConfig(
            stage=stage, min_replay=2, grasp_batch=2, blow_batch=4, width=8, blocks=0, seed=11
        ),
        env=SMALL,
        episodes=episodes,
        run=str(run),
        slot=3,
        max_steps=1,
        checkpoint_every=2,
    )


def _episode(method: str, policy, max_steps: int = 1, **kw):
    with UnfoldEnv(SMALL) as env:
        return run_episode(env, method, policy, V0, max_steps, **kw)


def test_a_resumed_run_equals_an_uninterrupted_one(tmp_path: Path) -> None:
    straight = train_in_process(_cfg(tmp_path / "a", 4), progress=False)
    train_in_process(_cfg(tmp_path / "b", 2), progress=False)  # stops, as if cut off
    resumed = train_in_process(_cfg(tmp_path / "b", 4), progress=False)
    assert straight["episodes"] == resumed["episodes"] == 4
    assert straight["updates"] == resumed["updates"]
    assert straight["updates"]["blow"] > 0 and straight["updates"]["grasp"] > 0
    a = safetensors.torch.load_file(str(tmp_path / "a/checkpoint/nets.safetensors"))
    b = safetensors.torch.load_file(str(tmp_path / "b/checkpoint/nets.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    lines = [json.loads(x) for x in (tmp_path / "b/metrics.jsonl").read_text().splitlines()]
    assert [ln["episode"] for ln in lines] == [0, 1, 2, 3]
    straight_lines = (tmp_path / "a/metrics.jsonl").read_text().splitlines()
    for x, y in zip(straight_lines, lines, strict=True):
        x = json.loads(x)
        assert x["coverage"] == y["coverage"] and x["loss"] == y["loss"]
    # The weights did train: they differ from a fresh learner's.
    fresh = Learner(_cfg(tmp_path / "c", 1).learner_config()).nets["blow"].state_dict()
    assert not torch.equal(a["blow.head.5.weight"], fresh["head.5.weight"])
    assert (tmp_path / "b/curves.png").stat().st_size > 10_000


def test_a_run_folder_of_another_stage_is_refused(tmp_path: Path) -> None:
    train_in_process(_cfg(tmp_path / "r", 1, stage="blow"), progress=False)
    with pytest.raises(ValueError, match=r"stage = 'blow': expected 'both'"):
        train_in_process(_cfg(tmp_path / "r", 2, stage="both"), progress=False)


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", *args], capture_output=True, text=True, timeout=600
    )


def test_train_then_eval_the_checkpoint_from_the_command_line(tmp_path: Path) -> None:
    res = run("train", "--method", "dextairity", "--episodes", "0", "--run", str(tmp_path))
    assert res.returncode == 2 and "episodes = 0" in res.stderr
    run_dir = tmp_path / "run"
    res = run(
        "train",
        "--method",
        "dextairity",
        "--stage",
        "blow",
        "--in-process",
        "--episodes",
        "2",
        "--task",
        "normal-rect",
        "--resolution",
        "16",
        "--max-steps",
        "1",
        "--min-replay",
        "2",
        "--width",
        "8",
        "--blocks",
        "0",
        "--run",
        str(run_dir),
        "--quiet",
    )
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout[: res.stdout.rindex("}") + 1])
    assert summary["episodes"] == 2 and summary["updates"]["blow"] > 0
    out = tmp_path / "eval"
    res = run(
        "eval",
        "--method",
        "dextairity",
        "--method",
        "dextairity-fixed",
        "--checkpoint",
        str(run_dir),
        "--task",
        "normal-rect",
        "--episodes",
        "1",
        "--workers",
        "1",
        "--resolution",
        "16",
        "--out",
        str(out),
        "--quiet",
    )
    assert res.returncode == 0, res.stderr
    rows = {r["method"]: r for r in json.loads((out / "results.json").read_text())["results"]}
    assert set(rows) == {"dextairity", "dextairity-fixed"}
    ep = rows["dextairity"]["per_episode"][0]
    assert len(ep["blows"][0]) == 4 and 0.0 < ep["final"] <= 1.2
    # A checkpoint for another method is refused with what it holds.
    res = run("eval", "--method", "flingbot", "--checkpoint", str(run_dir), "--out", str(out))
    assert res.returncode == 2 and "trained 'dextairity'" in res.stderr


@pytest.mark.parametrize(
    ("method", "net"), [("flingbot", "fling"), ("pick-place", "pick"), ("flingbot-plus", "grasp")]
)
def test_every_baseline_trains_its_network(tmp_path: Path, method: str, net: str) -> None:
    cfg = TrainConfig(
        learner=LearnerConfig(method=method, min_replay=1, grasp_batch=2, width=8, blocks=0),
        env=SMALL,
        episodes=1,
        run=str(tmp_path),
        max_steps=2,
    )
    summary = train_in_process(cfg, progress=False)
    learner = Learner.load(tmp_path)
    line = json.loads((tmp_path / "metrics.jsonl").read_text())
    steps = len(line["coverage"]) - 1
    assert steps >= 1 and len(learner.replays[net]) == steps == line["samples"]
    assert summary["updates"] == {net: 2}
    assert 0.0 <= learner.replays[net].state()["target"].min() <= 1.2


def test_eval_grasps_with_a_trained_grasp_network(tmp_path: Path) -> None:
    """--grasp-checkpoint: dextairity-fixed and flingbot-plus grasp with a grasp-stage run's
    network (greedy, the value map's best executable action) and keep their blow or fling."""
    from shared.learning.learner import load_grasp_policy

    cfg = replace(_cfg(tmp_path / "g", 1, stage="grasp"), max_steps=2)
    train_in_process(cfg, progress=False)
    run_dir = str(tmp_path / "g")
    env = UnfoldEnv(SMALL)
    for method in ("dextairity-fixed", "flingbot-plus"):
        policy = load_grasp_policy(run_dir, method)
        obs = env.reset(V0)
        rng = np.random.default_rng(0)
        decide = policy.fling if method == "flingbot-plus" else policy.grasp
        d = decide(env, obs, rng)
        # Greedy: the action is the best executable entry of the network's value map.
        assert d.info["policy"] == "learned"
        net = policy.nets["grasp"]
        with torch.no_grad():
            values = net(image_tensor(obs.rgb, net.config.image))[0].numpy()
        k, v, u = d.record["k"], d.record["v"], d.record["u"]
        assert d.info["predicted"] == pytest.approx(float(values[k, v, u]))
        angles = net.angles().numpy()
        better = np.argwhere((values > values[k, v, u]) & obs.mask[None])
        for kb, vb, ub in better:  # every better entry is one the cell would not execute
            assert env.check(Grasp((float(ub), float(vb)), float(angles[kb])))
        assert policy.blow(env, obs, rng).action == Blow(0.0, 0.0)  # the fixed blow is kept
        res = run_episode(env, method, policy, V0, 1)
        assert len(res.coverage) == 2 and not res.ended
        assert (len(res.blows) == 1) == (method == "dextairity-fixed")
    env.close()
    out = tmp_path / "eval"
    res = run(
        "eval", "--method", "dextairity-fixed", "--method", "flingbot-plus", "--method",
        "pick-place", "--grasp-checkpoint", run_dir, "--task", "normal-rect", "--episodes", "1",
        "--workers", "1", "--resolution", "16", "--max-steps", "1", "--out", str(out), "--quiet",
        "--stop", "--grip", "point",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    results = json.loads((out / "results.json").read_text())
    assert results["config"]["env"]["grip"] == "point" and results["config"]["stop"] is True
    rows = {r["method"]: r for r in results["results"]}
    for r in rows.values():  # an episode that stopped is not counted as ended early
        stopped = [e for e in r["per_episode"] if e["stopped"]]
        assert r["stopped"] == len(stopped) and all(
            e["ended"].startswith("stopped") for e in stopped
        )
        assert r["ended_early"] == sum(1 for e in r["per_episode"] if e["ended"]) - len(stopped)
    assert rows["pick-place"]["stopped"] == 0
    assert rows["dextairity-fixed"]["policy"] == rows["flingbot-plus"]["policy"] == "learned grasp"
    assert rows["pick-place"]["policy"] == "heuristic"
    assert "learned grasp" in res.stdout
    # A run that learned no grasp (the blow stage) is refused, naming what it trained.
    blow_dir = tmp_path / "b"
    train_in_process(_cfg(blow_dir, 1, stage="blow"), progress=False)
    res = run("eval", "--method", "flingbot-plus", "--grasp-checkpoint", str(blow_dir))
    assert res.returncode == 2 and "at stage 'blow'" in res.stderr
    res = run("eval", "--method", "pick-place", "--grasp-checkpoint", run_dir)
    assert res.returncode == 2 and "takes a learned grasp" in res.stderr


@pytest.mark.parametrize("value", [0.05, 1.5])
def test_a_stopping_policy_ends_the_episode_when_no_grasp_is_predicted_to_help(
    value: float,
) -> None:
    """stop=True: the episode ends before a grasp whose predicted coverage after the step is
    below the current coverage (the paper's policy stops by choosing a pivot off the cloth);
    the grasp's label is the coverage after the whole step (blows and place)."""
    from shared.policies.learned import LearnedPolicy
    from shared.policies.nets import GraspNet

    net = GraspNet(width=8, blocks=0)
    torch.nn.init.zeros_(net.fcn.head.weight)
    torch.nn.init.constant_(net.fcn.head.bias, value)  # predicts `value` everywhere
    for stop in (False, True):
        policy = LearnedPolicy("dextairity", {"grasp": net}, stage="grasp", stop=stop)
        seen: list[tuple] = []
        res = _episode(
            "dextairity-fixed", policy, 2, on_transition=lambda *t, seen=seen: seen.append(t)
        )
        labels = [t[3] for t in seen if t[0] == "grasp"]
        if stop and value < res.coverage[0]:
            assert res.stopped and len(res.coverage) == 1 and not labels
            assert (
                res.ended
                == f"stopped: predicted coverage 0.050 below the current {res.coverage[0]:.3f}"
            )
        else:
            assert not res.stopped and not res.ended and len(res.coverage) == 3
            assert labels == pytest.approx(res.coverage[1:])  # the coverage after each step


def test_an_export_holds_the_learned_networks_and_evaluates_and_starts_runs(
    tmp_path: Path,
) -> None:
    """`dextairity export`: the networks a run learned, its config and counters, no optimiser
    or replay; eval reads it as it reads the run (the same episodes), a new run starts from it
    (--init), and resuming it is refused with what to do instead."""
    from services.learner.service import LearnerService, LearnerServiceConfig
    from shared.learning.learner import load_grasp_policy

    run_dir = tmp_path / "g"
    train_in_process(_cfg(run_dir, 2, stage="grasp"), progress=False)
    out = tmp_path / "w"
    res = run("export", str(run_dir), "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert "stage 'grasp', 2 episodes" in res.stdout
    assert sorted(p.name for p in out.iterdir()) == ["nets.safetensors", "state.json"]
    full = safetensors.torch.load_file(str(run_dir / "checkpoint/nets.safetensors"))
    mine = safetensors.torch.load_file(str(out / "nets.safetensors"))
    assert {k.split(".")[0] for k in full} == {"grasp", "blow"}
    assert mine.keys() == {k for k in full if k.startswith("grasp.")}  # the blow never learned
    for k in mine:
        assert torch.equal(mine[k], full[k]), k
    state = json.loads((out / "state.json").read_text())
    ran = json.loads((run_dir / "checkpoint/state.json").read_text())
    assert state["weights_only"] and state["nets"] == ["grasp"]
    assert (state["config"], state["episodes"], state["updates"]) == (
        ran["config"], ran["episodes"], ran["updates"]
    )  # fmt: skip
    # Evaluation: the same greedy grasps and the same episode from the export as from the run.
    for method in ("dextairity-fixed", "flingbot-plus"):
        a = _episode(method, load_grasp_policy(run_dir, method))
        b = _episode(method, load_grasp_policy(out, method))
        assert (a.coverage, a.blows, a.robot_s) == (b.coverage, b.blows, b.robot_s)
    # Not resumable: it says so and names --init.
    with pytest.raises(ValueError, match=r"holds networks only .* --init"):
        Learner.load(out)
    res = run("export", str(run_dir), "--out", str(out))
    assert res.returncode == 2 and "already holds a checkpoint" in res.stderr
    # A new learner service starts from it: the weights it publishes are the export's.
    cfg = LearnerServiceConfig(
        run="n", runs_root=str(tmp_path), init=str(out), learner=_cfg(run_dir, 1).learner
    )
    svc = LearnerService(cfg, log=lambda s: None)
    version, blobs = svc.learner.weights()
    published = safetensors.torch.load(blobs["grasp"])
    assert version == 0 and all(torch.equal(published[k[6:]], v) for k, v in mine.items())
    assert svc.learner.extra["init"] == {"from": str(out), "episodes": 2, "episodes_total": 2,
                                         "nets_sha256": state["nets_sha256"]}  # fmt: skip
    assert cfg.init == str(out)  # --init names the export's folder
    assert svc.schedule_episodes == 0
    ahead = LearnerService(replace(cfg, explore_from=700), log=lambda s: None)
    assert ahead.schedule_episodes == 700 and ahead.learner.extra["explore_from"] == 700
    with pytest.raises(ValueError, match="explore_from = 700 with resume"):
        LearnerServiceConfig(run="n", runs_root=str(tmp_path), explore_from=700, resume=True)
    with pytest.raises(ValueError, match=r"init = .* with resume"):
        LearnerServiceConfig(run="n", runs_root=str(tmp_path), init=str(out), resume=True)
    # FlingBot+ starts from the dextairity grasp (the same network); FlingBot (its own) cannot.
    fp = LearnerService(
        replace(cfg, run="fp", learner=replace(cfg.learner, method="flingbot-plus")),
        log=lambda s: None,
    )
    _, blobs = fp.learner.weights()
    assert blobs.keys() == {"grasp"}
    assert all(
        torch.equal(safetensors.torch.load(blobs["grasp"])[k[6:]], v) for k, v in mine.items()
    )
    other = replace(cfg, learner=LearnerConfig(method="flingbot", width=8, blocks=0))
    with pytest.raises(
        ValueError, match=r"holds networks of method 'dextairity': expected 'flingbot'$"
    ):
        LearnerService(other, log=lambda s: None)
    # train --init reads it too.
    init_run = replace(_cfg(tmp_path / "i", 1, stage="both"), init=str(out))
    train_in_process(init_run, progress=False)


def test_a_flingbot_decision_weighs_only_widths_whose_grippers_land_on_the_cloth() -> None:
    """FlingBot's decoder ranks only (angle, width, centre) whose two grasp points lie on the
    cloth, exactly where the grasp would find them: a net whose best values are all at a width
    wider than the cloth (as on a tight pile) still flings, at a width that fits; where the
    former decoder (best values over the centres on the cloth, checked in turn) found a fling,
    it finds the same one."""
    import cv2

    from shared.envs.unfold import width_grasp_points, width_grasps_on_cloth
    from shared.learning.learner import load_policy
    from shared.policies.learned import MAX_DECODE_TRIES, best_first
    from shared.policies.nets import FLING_WIDTHS

    path = Path(__file__).resolve().parents[2] / "weights" / "flingbot-normal-rect"
    policy = load_policy(path, "flingbot")
    net = policy.nets["fling"]
    env = UnfoldEnv(EnvConfig(task="normal-rect"))
    obs = env.reset(V0, crumpled=False)  # a flat 0.4-0.7 m cloth: no 0.9 m grasp fits on it
    side, full = net.config.image, obs.mask.shape[0]
    small = cv2.resize(obs.mask.astype(np.uint8), (side, side), cv2.INTER_NEAREST) > 0
    angles = net.angles().numpy()
    grid = (np.mgrid[0:side, 0:side][::-1].transpose(1, 2, 0) + 0.5) * (full / side)
    ends = width_grasps_on_cloth(env.camera, obs.mask, grid, angles, FLING_WIDTHS)
    assert not ends[:, -1].any() and ends[:, 0].sum() > 100
    rng = np.random.default_rng(0)
    for k, s, v, u in zip(*(rng.integers(0, n, 400) for n in ends.shape), strict=True):
        pts, _ = width_grasp_points(env.camera, obs, grid[v, u], float(angles[k]), FLING_WIDTHS[s])
        assert ends[k, s, v, u] == (pts is not None)

    def values() -> np.ndarray:
        with torch.no_grad():
            return net(image_tensor(obs.rgb, side))[0].numpy()

    def former() -> Fling | None:  # the decoder before: centres on the cloth, checked in turn
        centres = np.broadcast_to(small, ends.shape)
        for k, s, v, u in best_first(values(), centres, MAX_DECODE_TRIES):
            a = Fling(tuple(grid[v, u]), float(angles[k]), FLING_WIDTHS[int(s)])
            if env.check(a) is None:
                return a
        return None

    d = policy.fling(env, obs, np.random.default_rng(0))
    assert d is not None and d.action == former()  # the shipped net: the same fling as before
    with torch.no_grad():
        net.fcn.head.bias[-1] += 10.0  # every best value at 0.9 m, wider than the cloth
    assert former() is None  # the former decoder would have ended the episode
    d = policy.fling(env, obs, np.random.default_rng(0))
    assert d is not None and env.check(d.action) is None and d.action.width < FLING_WIDTHS[-1]
    env.close()


@pytest.mark.parametrize(
    ("folder", "trained"),
    [
        ("grasp-normal-rect", ("dextairity", "grasp")),
        ("grasp-flingbot-plus-normal-rect", ("flingbot-plus", "both")),
    ],
)
def test_the_shipped_grasp_networks_are_trained_exports(folder: str, trained) -> None:
    """weights/FOLDER: a grasp export (DextAIRity's with the fixed blow, FlingBot+'s with the
    fling) that loads for both methods that take a learned grasp, and whose values are
    coverages (an untrained net's are ~0)."""
    from shared.learning.learner import GRASP_METHODS, load_grasp_policy

    path = Path(__file__).resolve().parents[2] / "weights" / folder
    _, state = Learner.read_state(path)  # checks the SHA-256
    assert state["weights_only"] and state["nets"] == ["grasp"]
    assert (state["config"]["method"], state["config"]["stage"]) == trained
    assert state["episodes"] >= 500 and state["updates"]["grasp"] >= 2 * state["episodes"]
    assert state["episodes_total"] >= state["episodes"]  # with the runs it continued
    env = UnfoldEnv(EnvConfig(task="large-rect", resolution=16))
    obs = env.reset(V0)
    for method in GRASP_METHODS:
        policy = load_grasp_policy(path, method)
        decide = policy.fling if method == "flingbot-plus" else policy.grasp
        d = decide(env, obs, np.random.default_rng(0))
        assert d.info["policy"] == "learned" and 0.3 <= d.info["predicted"] <= 1.1
        assert isinstance(d.action, Fling if method == "flingbot-plus" else Grasp)
        assert env.check(d.action) is None  # an executable grasp
    env.close()


@pytest.mark.parametrize(
    ("folder", "model"),
    [("dextairity-xlarge-rect", "as-is"), ("dextairity-xlarge-rect-paper", "paper")],
)
def test_the_shipped_dextairity_export_holds_grasp_and_blow_and_can_be_continued(
    folder: str, model: str
) -> None:
    """weights/dextairity-xlarge-rect (and its continuation at the paper's cloth model, the
    networks of `results --model paper`): DextAIRity's grasp and blow networks in one export
    that runs the learned method, gives dextairity-fixed its grasp, says how it was made (the
    network it started from, the cloth model, the code's commit) and carries what continuing
    it needs."""
    from shared.learning.learner import load_grasp_policy, load_policy, net_hashes
    from shared.sim.catalog import RECT_MODELS

    path = Path(__file__).resolve().parents[2] / "weights" / folder
    _, state = Learner.read_state(path)  # checks the SHA-256
    assert state["nets"] == ["blow", "grasp"] or sorted(state["nets"]) == ["blow", "grasp"]
    assert (state["config"]["method"], state["config"]["stage"]) == ("dextairity", "both")
    assert state["episodes"] >= 100 and state["updates"]["blow"] >= state["episodes"]
    assert set(state["schedule"]) == {"grasp", "blow"} and (path / "optim.safetensors").is_file()
    assert state["nets_sha256"] == net_hashes(path)
    made = state["made_with"]
    assert made["run"]["config"]["env"]["task"] == "xlarge-rect"
    env_cfg = made["run"]["config"]["env"]  # (spacing and bending: none before they existed)
    trained_at = {k: env_cfg.get(k) for k in ("spacing", "bending")}
    assert trained_at == {"spacing": None, "bending": None, **RECT_MODELS[model]}
    assert len(made["exported"]["commit"]) >= 40
    assert state["init"]["nets_sha256"]["grasp"]  # the grasp network it started from
    env = UnfoldEnv(EnvConfig(task="xlarge-rect", resolution=16))
    obs = env.reset(V0)
    policy = load_policy(path, "dextairity")
    d = policy.blow(env, obs, np.random.default_rng(0))
    assert d.info["policy"] == "learned" and len(d.info["scores"]) == 64
    assert 0.1 <= d.info["predicted"] <= 1.1  # a coverage, not an untrained net's ~0
    spec = env.action_spec()  # (a blow is checked against a held cloth; this one is not)
    assert isinstance(d.action, Blow) and abs(d.action.px) <= spec.blow_px
    assert abs(d.action.rz) <= spec.blow_rz
    g = load_grasp_policy(path, "dextairity-fixed").grasp(env, obs, np.random.default_rng(0))
    assert g.info["policy"] == "learned" and isinstance(g.action, Grasp)
    env.close()


def test_a_run_continues_from_an_export_with_its_optimiser_and_schedules(tmp_path: Path) -> None:
    """Training over several sittings: `export --optimiser` keeps Adam's state and where the
    exploration schedules are; `--init EXPORT --continue` in a new run (another session, a
    new machine: nothing but the export) goes on with the same networks, the same optimiser
    state and the same exploration rates."""
    from services.learner.service import LearnerService, LearnerServiceConfig

    run_dir = tmp_path / "g"
    train_in_process(_cfg(run_dir, 3, stage="both"), progress=False)
    out = tmp_path / "w"
    res = run("export", str(run_dir), "--out", str(out), "--optimiser")
    assert res.returncode == 0, res.stderr
    state = json.loads((out / "state.json").read_text())
    assert state["schedule"] == {"grasp": 3, "blow": 3}
    assert state["made_with"]["run"]["config"]["env"]["resolution"] == 16  # how it was made
    assert len(state["made_with"]["exported"]["commit"]) >= 40
    assert set(state["nets_sha256"]) == {"grasp", "blow"}
    old = Learner.load(run_dir)
    cfg = LearnerServiceConfig(
        run="c", runs_root=str(tmp_path), init=str(out), continue_run=True, learner=old.config
    )
    svc = LearnerService(cfg, log=lambda s: None)
    assert svc.learner.eps() == old.eps()  # the schedules go on
    assert svc.learner.extra["explore_from"] == 3 and svc.learner.episodes == 0
    for n in ("grasp", "blow"):
        a, b = old.optims[n].state_dict()["state"], svc.learner.optims[n].state_dict()["state"]
        assert a.keys() == b.keys() and all(
            torch.equal(a[p]["exp_avg"], b[p]["exp_avg"]) and a[p]["step"] == b[p]["step"]
            for p in a
        )
        for (k, v), w in zip(old.nets[n].state_dict().items(),
                             svc.learner.nets[n].state_dict().values(), strict=True):  # fmt: skip
            assert torch.equal(v, w), k
    # An export without its optimiser cannot be continued; --continue takes the schedules.
    plain = tmp_path / "p"
    assert run("export", str(run_dir), "--out", str(plain)).returncode == 0
    with pytest.raises(ValueError, match="holds no optimiser to continue"):
        LearnerServiceConfig(run="d", runs_root=str(tmp_path), init=str(plain), continue_run=True)
    with pytest.raises(ValueError, match="leave out --explore-from"):
        LearnerServiceConfig(run="d", runs_root=str(tmp_path), init=str(out), continue_run=True,
                             explore_from=5)  # fmt: skip
    # Continuing keeps the exploration schedule: another horizon is refused, naming the flag.
    other = replace(old.config, blow_horizon=old.config.blow_horizon + 7)
    with pytest.raises(ValueError, match=f"pass --blow-horizon {old.config.blow_horizon} "):
        LearnerServiceConfig(run="d", runs_root=str(tmp_path), init=str(out), continue_run=True,
                             learner=other)  # fmt: skip


def test_a_half_export_is_half_the_bytes_and_continues_the_same_training(tmp_path: Path) -> None:
    """`export --half` (how weights/ ships): the networks in float16, Adam's moments in
    bfloat16, half the bytes; it loads into float32 networks that agree with the run's to
    float16's precision, and --continue takes its optimiser as float32 moments."""
    from services.learner.service import LearnerService, LearnerServiceConfig

    run_dir = tmp_path / "g"
    train_in_process(_cfg(run_dir, 3, stage="both"), progress=False)
    full, half = tmp_path / "full", tmp_path / "half"
    assert run("export", str(run_dir), "--out", str(full), "--optimiser").returncode == 0
    res = run("export", str(run_dir), "--out", str(half), "--optimiser", "--half")
    assert res.returncode == 0, res.stderr
    for f in ("nets.safetensors", "optim.safetensors"):
        ratio = (half / f).stat().st_size / (full / f).stat().st_size
        assert 0.45 < ratio < 0.55, (f, ratio)
    state = json.loads((half / "state.json").read_text())
    assert state["dtype"] == {"nets": "float16", "optim": "bfloat16"}
    stored = safetensors.torch.load_file(str(half / "optim.safetensors"))
    assert {v.dtype for k, v in stored.items() if k.endswith("exp_avg_sq")} == {torch.bfloat16}
    old = Learner.load(run_dir)
    cfg = LearnerServiceConfig(
        run="c", runs_root=str(tmp_path), init=str(half), continue_run=True, learner=old.config
    )
    svc = LearnerService(cfg, log=lambda s: None)
    for n in ("grasp", "blow"):
        for (k, v), w in zip(old.nets[n].state_dict().items(),
                             svc.learner.nets[n].state_dict().values(), strict=True):  # fmt: skip
            assert w.dtype == v.dtype  # float32 again
            if v.is_floating_point():
                assert torch.equal(w, v.half().float()), k  # float16's rounding, nothing else
        a, b = old.optims[n].state_dict()["state"], svc.learner.optims[n].state_dict()["state"]
        for p in a:
            assert b[p]["exp_avg_sq"].dtype == torch.float32 and a[p]["step"] == b[p]["step"]
            assert torch.allclose(b[p]["exp_avg_sq"], a[p]["exp_avg_sq"], rtol=1 / 64, atol=0)
        assert (a[0]["exp_avg_sq"] > 0).any() and (b[0]["exp_avg_sq"] > 0).any()
    x, act = torch.rand(1, 3, 128, 128), torch.rand(64, 2) * 2 - 1
    a, b = old.nets["blow"].eval(), svc.learner.nets["blow"].eval()
    with torch.no_grad():
        ya, yb = a(x, act), b(x, act)
    assert (ya - yb).abs().max() < 1e-3 * max(1.0, float(ya.abs().max()))
    # --max-mb spreads the tensors over files under the limit; they read back the same.
    from shared.learning.learner import net_hashes, read_tensors

    parts = tmp_path / "parts"
    res = run("export", str(run_dir), "--out", str(parts), "--optimiser", "--half",
              "--max-mb", "1")  # fmt: skip
    assert res.returncode == 0, res.stderr
    files = sorted(p.name for p in parts.glob("*.safetensors"))
    assert "nets.1.safetensors" in files and "optim.1.safetensors" in files
    assert all((parts / f).stat().st_size < 1.2e6 for f in files)
    assert set(json.loads((parts / "state.json").read_text())["sha256"]) == set(files)
    assert net_hashes(parts) == net_hashes(half)
    for stem in ("nets", "optim"):
        a, b = read_tensors(parts, stem), read_tensors(half, stem)
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
