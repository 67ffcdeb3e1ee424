"""The multi-host deployment on one machine: a router, a learner and two actors in separate
Linux network namespaces joined by a bridge, talking only through the router."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROLES = ("router", "learner", "actor0", "actor1")


def _ip(*args: str, ns: str | None = None) -> None:
    cmd = ["ip", *args] if ns is None else ["ip", "netns", "exec", ns, "ip", *args]
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=30)


@pytest.fixture
def namespaces():
    tag = uuid.uuid4().hex[:5]
    bridge = f"dxb{tag}"
    made: list[str] = []
    try:
        if os.geteuid() != 0:
            pytest.skip("network namespaces need root")
        _ip("link", "add", bridge, "type", "bridge")
        _ip("link", "set", bridge, "up")
        for i, role in enumerate(ROLES):
            ns = f"dx{tag}{role}"
            _ip("netns", "add", ns)
            made.append(ns)
            host, inner = f"dxv{tag}{i}", f"dxi{tag}{i}"
            _ip("link", "add", host, "type", "veth", "peer", "name", inner)
            _ip("link", "set", inner, "netns", ns)
            _ip("link", "set", host, "master", bridge)
            _ip("link", "set", host, "up")
            _ip("addr", "add", f"10.77.{int(tag, 16) % 250}.{i + 1}/24", "dev", inner, ns=ns)
            _ip("link", "set", inner, "up", ns=ns)
            _ip("link", "set", "lo", "up", ns=ns)
    except (subprocess.CalledProcessError, FileNotFoundError, OSError) as e:
        for ns in made:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        subprocess.run(["ip", "link", "del", bridge], capture_output=True)
        msg = e.stderr.strip() if isinstance(e, subprocess.CalledProcessError) else str(e)
        pytest.skip(f"cannot make network namespaces here: {msg}")
    subnet = f"10.77.{int(tag, 16) % 250}"
    yield {  # role: (namespace, address, the host side of its link: down = a partition)
        role: (ns, f"{subnet}.{i + 1}", f"dxv{tag}{i}")
        for i, (role, ns) in enumerate(zip(ROLES, made, strict=True))
    }
    for ns in made:
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)
    subprocess.run(["ip", "link", "del", bridge], capture_output=True)


def stop_all(procs: list[subprocess.Popen]) -> None:
    """SIGTERM every process still running, then wait for each (kill after 60 s)."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(60)
        except subprocess.TimeoutExpired:
            p.kill()


def test_router_learner_and_actors_in_separate_namespaces(namespaces, tmp_path: Path) -> None:
    def run_in(role: str, *args: str, log: str) -> subprocess.Popen:
        ns = namespaces[role][0]
        cmd = ["ip", "netns", "exec", ns, sys.executable, "-m", "services.cli", *args]
        return subprocess.Popen(cmd, stdout=(tmp_path / log).open("w"), stderr=subprocess.STDOUT)

    router_ep = f"tcp/{namespaces['router'][1]}:7447"
    common = [
        "--run",
        "ns",
        "--runs-root",
        str(tmp_path / "runs"),
        "--mode",
        "client",
        "--connect",
        router_ep,
    ]
    small = ["--width", "8", "--blocks", "0"]
    procs = [run_in("router", "router", "--listen", router_ep, log="router.log")]
    try:
        learner = run_in("learner", "learner", *common, "--episodes", "3", *small, log="l.log")
        procs.append(learner)
        for k in range(2):
            procs.append(
                run_in(
                    f"actor{k}",
                    "actor",
                    *common,
                    "--id",
                    f"a{k}",
                    "--slot",
                    str(k),
                    "--task",
                    "normal-rect",
                    "--resolution",
                    "16",
                    "--max-steps",
                    "1",
                    *small,
                    log=f"a{k}.log",
                )
            )
        code = learner.wait(400)
        log = (tmp_path / "l.log").read_text()
        assert code == 0, log[-3000:]
        assert "a0 joined" in log and "a1 joined" in log
        files = sorted((tmp_path / "runs" / "ns" / "episodes").glob("*/*.mcap"))
        assert len(files) == 3
        # Clients talk through the router only (the learner listens nowhere).
        assert f"connected to ['{router_ep}']" in log
    finally:
        stop_all(procs)


@pytest.mark.parametrize(
    "name", sorted(p.name for p in (Path(__file__).parents[2] / "deploy").glob("*.json5"))
)
def test_deploy_configs_are_valid_zenoh_configs(name: str) -> None:
    import zenoh

    path = Path(__file__).parents[2] / "deploy" / name
    zenoh.Config.from_file(str(path))  # raises on an unknown key or a bad value
    text = path.read_text()
    assert "multicast: { enabled: false }" in text


MAKE_CERTS = Path(__file__).parents[2] / "deploy" / "make-certs"
PROBE = """
import json, os, sys, time, zenoh
ep, tls_dir, ca = sys.argv[1], sys.argv[2], sys.argv[3]

def client(name, ca=ca):
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([ep]))
    c.insert_json5("connect/timeout_ms", "3000")  # give up instead of retrying for ever
    c.insert_json5("connect/exit_on_failure", "true")
    c.insert_json5("scouting/multicast/enabled", "false")
    tls = {"root_ca_certificate": ca, "enable_mtls": name is not None}
    if name:
        tls |= {"connect_private_key": f"{tls_dir}/{name}-key.pem",
                "connect_certificate": f"{tls_dir}/{name}-cert.pem"}
    c.insert_json5("transport/link/tls", json.dumps(tls))
    return zenoh.open(c)

def refused(make):
    try:
        make().close()
    except Exception:
        return True
    return False

out = {"no_cert": refused(lambda: client(None)),
       "plain_tcp": refused(lambda: zenoh.open(zenoh.Config.from_json5(json.dumps(
           {"mode": "client", "connect": {"endpoints": [ep.replace("tls/", "tcp/")],
                                          "timeout_ms": 3000, "exit_on_failure": True},
            "scouting": {"multicast": {"enabled": False}}})))),
       "other_ca": refused(lambda: client("actor-1.lab", ca=sys.argv[4]))}
got = []
learner = client("learner.lab")
learner.declare_subscriber("dextairity/acl/**", lambda s: got.append(str(s.key_expr)))
actor = client("actor-1.lab")
time.sleep(1.0)
actor.put("dextairity/acl/weights", b"forged")
actor.put("dextairity/acl/acks/actor-2", b"forged")
actor.put("dextairity/acl/transitions/actor-1", b"allowed")
time.sleep(1.0)
out["learner_got"] = got
print(json.dumps(out), flush=True)
actor.close()
learner.close()
os._exit(0)  # no wait on Zenoh's threads
"""


def play_unit(unit: Path, host: str, instance: str = "") -> list[str]:
    """What systemd would run for an installed unit (this machine has no systemd): its
    ExecStart with its EnvironmentFile's variables, %i and %H (the host: a namespace here)."""
    import re
    import shlex

    lines = unit.read_text().splitlines()
    env: dict[str, str] = {}
    for line in lines:
        if line.startswith("EnvironmentFile="):
            for e in Path(line.split("=", 1)[1]).read_text().splitlines():
                if e and not e.startswith("#"):
                    k, v = e.split("=", 1)
                    env[k] = v
    cmd = next(x.split("=", 1)[1] for x in lines if x.startswith("ExecStart="))
    cmd = cmd.replace("%i", instance).replace("%H", host)
    cmd = re.sub(r"\$\{(\w+)\}", lambda m: env.get(m.group(1), ""), cmd)
    words = []
    for w in shlex.split(cmd.replace("$$", "\0")):  # $$ is systemd's escaped $
        if re.fullmatch(r"\$\w+", w):  # $VAR as a word: split at whitespace
            words += env.get(w[1:], "").split()
        else:
            words.append(w.replace("\0", "$"))
    return words


def test_a_secure_site_brought_up_by_the_deploy_scripts(namespaces, tmp_path: Path) -> None:
    """A cluster operator's path, in four network namespaces: certificates by deploy/make-certs,
    a host list brought up by deploy/site-up (a dry run first: it prints and installs nothing;
    then --apply over a namespace 'ssh'), each host's role installed by deploy/install-role
    (unit, Zenoh config with mutual TLS and access control, certificates, environment), and
    the installed units run as systemd would: the learner and two actors connect through the
    router with their certificates, the run completes and its end stops the actors. Then a
    client without a certificate, with one from another authority, or over plain TCP is
    refused, and an actor's forged weights and acks never reach the learner while its
    transitions do."""
    import shutil

    if shutil.which("openssl") is None:
        pytest.skip("deploy/make-certs needs openssl")
    repo = Path(__file__).parents[2]
    router_ip = namespaces["router"][1]
    tls = tmp_path / "tls"
    for args in (["ca"], ["host", "router.lab", router_ip], ["host", "learner.lab"],
                 ["host", "actor-1.lab"], ["host", "actor-2.lab"]):  # fmt: skip
        subprocess.run([str(MAKE_CERTS), str(tls), *args], check=True, capture_output=True)
    other = tmp_path / "other"
    for args in (["ca"], ["host", "actor-1.lab"]):
        subprocess.run([str(MAKE_CERTS), str(other), *args], check=True, capture_output=True)
    ep = f"tls/{router_ip}:7447"
    runs = tmp_path / "runs"
    hosts = {role: namespaces[role][0] for role in ROLES}
    small = f"--width 8 --blocks 0 --runs-root {runs}"

    def line(role: str, ns_role: str, name: str, *env: str) -> str:
        root = tmp_path / "hosts" / ns_role
        envs = " ".join(f"--env '{e}'" for e in env)
        return (f"{role} {hosts[ns_role]} --secure --certs {tls} --name {name} "
                f"--root {root} --prefix {repo} {envs}")  # fmt: skip

    site = tmp_path / "site.txt"
    site.write_text("\n".join([
        "# the test site: actors first here, site-up still starts the router first",
        line("actor", "actor0", "actor-1.lab", "RUN=sec", f"ROUTER={ep}", "SLOT_BASE=0",
             f"ARGS=--resolution 16 --max-steps 1 {small}"),
        line("actor", "actor1", "actor-2.lab", "RUN=sec", f"ROUTER={ep}", "SLOT_BASE=100",
             f"ARGS=--resolution 16 --max-steps 1 {small}"),
        line("router", "router", "router.lab"),
        line("learner", "learner", "learner.lab", "RUN=sec", f"ROUTER={ep}",
             f"ARGS=--episodes 3 {small}"),
    ]) + "\n")  # fmt: skip
    site_up = [str(repo / "deploy" / "site-up"), str(site)]
    dry = subprocess.run(site_up, capture_output=True, text=True, timeout=60)
    assert dry.returncode == 0, dry.stderr
    order = [x.split(":", 1)[0] for x in dry.stdout.splitlines()]
    assert order == [hosts[r] for r in ("router", "learner", "actor0", "actor1")]
    assert "dry run: nothing done" in dry.stderr and not (tmp_path / "hosts").exists()
    ssh = str(repo / "tests" / "support" / "netns-ssh")
    up = subprocess.run([*site_up, "--apply", "--ssh", ssh], capture_output=True, text=True,
                        timeout=120)  # fmt: skip
    assert up.returncode == 0, up.stderr + up.stdout
    assert up.stdout.count("installed under") == 4
    etc = {r: tmp_path / "hosts" / r / "etc" for r in ROLES}
    assert '"tcp/' not in (etc["router"] / "dextairity" / "router.json5").read_text()
    key = etc["actor0"] / "dextairity" / "tls" / "client-key.pem"
    assert oct(key.stat().st_mode)[-3:] == "600"  # readable by its owner only

    def start_unit(role: str, unit: str, log: str, instance: str = "") -> subprocess.Popen:
        argv = play_unit(etc[role] / "systemd" / "system" / unit, role, instance)
        cmd = ["ip", "netns", "exec", hosts[role], *argv]
        return subprocess.Popen(cmd, stdout=(tmp_path / log).open("w"), stderr=subprocess.STDOUT,
                                cwd=tmp_path)  # fmt: skip

    procs = [start_unit("router", "dextairity-router.service", "router.log")]
    try:
        learner = start_unit("learner", "dextairity-learner.service", "l.log")
        procs.append(learner)
        actors = [start_unit(f"actor{k}", "dextairity-actor@.service", f"a{k}.log", "0")
                  for k in range(2)]  # fmt: skip
        procs += actors
        code = learner.wait(400)
        log = (tmp_path / "l.log").read_text()
        assert code == 0, log[-3000:] + (tmp_path / "router.log").read_text()[-2000:]
        assert "actor actor0-0 joined" in log and "actor actor1-0 joined" in log
        assert len(list((runs / "sec" / "episodes").glob("*/*.mcap"))) == 3
        for k, a in enumerate(actors):  # the run's end reached them through the router
            assert a.wait(60) == 0
            assert "the learner says the run is complete" in (tmp_path / f"a{k}.log").read_text()
        assert "slot 100" in (tmp_path / "a1.log").read_text()  # SLOT_BASE + %i
        probe = tmp_path / "probe.py"
        probe.write_text(PROBE)
        res = subprocess.run(
            ["ip", "netns", "exec", hosts["actor0"], sys.executable, str(probe), ep,
             str(tls), str(tls / "ca.pem"), str(other / "ca.pem")],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert res.returncode == 0, res.stderr[-3000:]
        out = json.loads(res.stdout.strip().splitlines()[-1])
        assert out["no_cert"] and out["plain_tcp"] and out["other_ca"], out
        assert out["learner_got"] == ["dextairity/acl/transitions/actor-1"], out
    finally:
        stop_all(procs)


def test_partitions_lose_nothing_and_store_nothing_twice(namespaces, tmp_path: Path) -> None:
    """An actor's link taken down in the middle of an episode for longer than Zenoh's lease
    (10 s) and brought back, then the learner's: the learner keeps training on the other actor
    meanwhile and says the actor was lost and is back; the actors keep collecting while the
    learner is away and resend; every acknowledged episode is stored, none twice, the one
    cut by the partition whole."""
    import time

    from shared.recording.episodes import read_episode
    from shared.transport.outbox import Outbox

    router_ep = f"tcp/{namespaces['router'][1]}:7447"
    runs = tmp_path / "runs"
    common = ["--run", "part", "--runs-root", str(runs), "--mode", "client", "--connect",
              router_ep, "--width", "8", "--blocks", "0"]  # fmt: skip

    def run_in(role: str, *args: str, log: str) -> subprocess.Popen:
        cmd = ["ip", "netns", "exec", namespaces[role][0], sys.executable, "-m", "services.cli",
               *args]  # fmt: skip
        return subprocess.Popen(cmd, stdout=(tmp_path / log).open("w"), stderr=subprocess.STDOUT)

    def link(role: str, state: str) -> None:
        _ip("link", "set", namespaces[role][2], state)

    def wait(pred, timeout: float, what: str) -> None:
        end = time.time() + timeout
        while not pred():
            assert time.time() < end, f"timed out waiting for {what}"
            time.sleep(0.1)

    llog = tmp_path / "l.log"

    def stored(source: str) -> int:
        return len(list((runs / "part" / "episodes" / source).glob("*.mcap")))

    procs = [run_in("router", "router", "--listen", router_ep, log="router.log")]
    try:
        # No --episodes: on a quiet machine a short run could end before the learner's cut.
        procs.append(run_in("learner", "learner", *common, log="l.log"))
        for k in range(2):
            procs.append(run_in(f"actor{k}", "actor", *common, "--id", f"a{k}", "--slot", str(k),
                                "--task", "normal-rect", "--resolution", "16", "--max-steps",
                                "3", "--keep-sent", log=f"a{k}.log"))  # fmt: skip
        box = Outbox(runs / "part" / "actors" / "a0", keep_sent=True)
        wait(lambda: stored("a0") >= 1 and any(r for _, r in box.abandoned()), 300,
             "a0 in the middle of an episode after one stored")  # fmt: skip
        cut = next(e for e, r in box.abandoned() if r)
        link("actor0", "down")
        a1_before = stored("a1")
        time.sleep(15.0)  # longer than the lease: the router drops a0's session
        assert stored("a1") > a1_before, "the learner went on with the other actor"
        assert "actor a0 lost" in llog.read_text()
        link("actor0", "up")
        wait(lambda: llog.read_text().count("actor a0 joined") >= 2, 120, "a0 back")
        cut_file = runs / "part" / "episodes" / "a0" / f"{cut:06d}.mcap"
        wait(cut_file.exists, 120, "the episode the partition cut")
        # The learner's link: the actors keep collecting into their outboxes, then resend.
        link("learner", "down")
        boxes = [Outbox(runs / "part" / "actors" / f"a{k}", keep_sent=True) for k in range(2)]
        time.sleep(3.0)  # what was in flight has landed
        begun = [b.next_episode() for b in boxes]
        acked = [len(b.sent()) for b in boxes]
        time.sleep(12.0)
        now = [b.next_episode() for b in boxes]
        assert all(n > b for n, b in zip(now, begun, strict=True))  # they kept collecting
        assert [len(b.sent()) for b in boxes] == acked  # no ack crossed the partition
        n_before = stored("a0") + stored("a1")
        assert procs[1].poll() is None, "the learner is still running through its cut"
        link("learner", "up")
        for a in ("a0", "a1"):  # both lost and back from the learner's side
            wait(lambda a=a: llog.read_text().count(f"actor {a} joined") >= (3 if a == "a0" else 2),
                 120, f"{a} back after the learner's cut")  # fmt: skip
        wait(lambda: stored("a0") + stored("a1") >= n_before + 4, 300, "the resent episodes")
        procs[1].send_signal(signal.SIGTERM)  # it checkpoints and exits 0
        assert procs[1].wait(120) == 0, llog.read_text()[-3000:]
    finally:
        for role in ("actor0", "learner"):
            link(role, "up")
        stop_all(procs)
    log = llog.read_text()
    # The run's view (its "alive" plot is the metrics' actor_ids): a0 there, gone, back.
    from shared.recording.episodes import read_metrics

    seen = [("a0" in m.actor_ids) for m in read_metrics(runs / "part" / "learner")]
    seen = seen[seen.index(True) :]  # from when it first joined
    changes = [a for a, b in itertools.pairwise(seen) if a != b]
    assert changes[:2] == [True, False], seen  # lost, then back
    # a0: joined, lost and back (its partition), lost and back again (the learner's)
    assert log.count("actor a0 lost") >= 2 and log.count("actor a0 joined") >= 3
    assert log.count("actor a1 lost") >= 1 and log.count("actor a1 joined") >= 2
    for k in range(2):
        files = sorted((runs / "part" / "episodes" / f"a{k}").glob("*.mcap"))
        names = [f.stem for f in files]
        assert len(names) == len(set(names))  # one file per episode: nothing stored twice
        sent = {e for e, _ in Outbox(runs / "part" / "actors" / f"a{k}", keep_sent=True).sent()}
        assert sent <= {int(n) for n in names}, "every acknowledged episode is stored"
        for f in files:
            ep = read_episode(f)
            if ep["end"].complete:
                steps = [m["step"] for _, _, m in ep["transitions"]]
                assert steps == list(range(ep["end"].transitions))  # whole, in order
    ep = read_episode(cut_file)
    assert ep["end"].complete, f"episode {cut} (cut by the partition) was stored whole"
