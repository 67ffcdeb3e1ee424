"""The multi-host deployment on one machine: a router, a learner and two actors in separate
Linux network namespaces joined by a bridge, talking only through the router."""

from __future__ import annotations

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
    yield {
        role: (ns, f"{subnet}.{i + 1}")
        for i, (role, ns) in enumerate(zip(ROLES, made, strict=True))
    }
    for ns in made:
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)
    subprocess.run(["ip", "link", "del", bridge], capture_output=True)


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
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(60)
            except subprocess.TimeoutExpired:
                p.kill()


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


def test_a_secure_site_mutual_tls_and_access_control(namespaces, tmp_path: Path) -> None:
    """deploy/router-acl.json5 and client-tls.json5 as an operator uses them, certificates
    made by deploy/make-certs at test time: learner and actors connect through the router with
    their certificates and a run completes; a client without a certificate, with one from
    another authority, or over plain TCP is refused; an actor's forged weights and acks never
    reach the learner while its transitions do."""
    import shutil

    if shutil.which("openssl") is None:
        pytest.skip("deploy/make-certs needs openssl")
    router_ip = namespaces["router"][1]
    tls = tmp_path / "tls"
    for args in (["ca"], ["host", "router.lab", router_ip], ["host", "learner.lab"],
                 ["host", "actor-1.lab"], ["host", "actor-2.lab"]):  # fmt: skip
        subprocess.run([str(MAKE_CERTS), str(tls), *args], check=True, capture_output=True)
    other = tmp_path / "other"
    for args in (["ca"], ["host", "actor-1.lab"]):
        subprocess.run([str(MAKE_CERTS), str(other), *args], check=True, capture_output=True)
    deploy = Path(__file__).parents[2] / "deploy"

    def config(name: str, host: str) -> str:
        """The shipped file with this host's certificates where /etc/dextairity/tls/ is."""
        d = tmp_path / "etc" / host
        d.mkdir(parents=True)
        shutil.copy(tls / "ca.pem", d / "ca.pem")
        kind = "router" if host == "router.lab" else "client"
        shutil.copy(tls / f"{host}-cert.pem", d / f"{kind}-cert.pem")
        shutil.copy(tls / f"{host}-key.pem", d / f"{kind}-key.pem")
        text = (deploy / name).read_text().replace("/etc/dextairity/tls", str(d))
        (d / name).write_text(text)
        return str(d / name)

    router_cfg = config("router-acl.json5", "router.lab")
    assert '"tcp/' not in Path(router_cfg).read_text()  # no plain-TCP listener
    ep = f"tls/{router_ip}:7447"

    def run_in(role: str, *args: str, log: str) -> subprocess.Popen:
        ns = namespaces[role][0]
        cmd = ["ip", "netns", "exec", ns, sys.executable, "-m", "services.cli", *args]
        return subprocess.Popen(cmd, stdout=(tmp_path / log).open("w"), stderr=subprocess.STDOUT)

    common = ["--run", "sec", "--runs-root", str(tmp_path / "runs"), "--mode", "client",
              "--connect", ep, "--width", "8", "--blocks", "0"]  # fmt: skip
    procs = [run_in("router", "router", "--config", router_cfg, log="router.log")]
    try:
        learner = run_in("learner", "learner", *common, "--episodes", "3", "--zenoh-config",
                         config("client-tls.json5", "learner.lab"), log="l.log")  # fmt: skip
        procs.append(learner)
        actors = []
        for k in range(2):
            cert = config("client-tls.json5", f"actor-{k + 1}.lab")
            args = ["--id", f"actor-{k + 1}", "--slot", str(k), "--task", "normal-rect",
                    "--resolution", "16", "--max-steps", "1", "--zenoh-config", cert]  # fmt: skip
            actors.append(run_in(f"actor{k}", "actor", *common, *args, log=f"a{k}.log"))
        procs += actors
        code = learner.wait(400)
        log = (tmp_path / "l.log").read_text()
        assert code == 0, log[-3000:] + (tmp_path / "router.log").read_text()[-2000:]
        assert "actor-1 joined" in log and "actor-2 joined" in log
        assert len(list((tmp_path / "runs" / "sec" / "episodes").glob("*/*.mcap"))) == 3
        for k, a in enumerate(actors):  # the run's end reached them through the router
            assert a.wait(60) == 0
            assert "the learner says the run is complete" in (tmp_path / f"a{k}.log").read_text()
        probe = tmp_path / "probe.py"
        probe.write_text(PROBE)
        res = subprocess.run(
            ["ip", "netns", "exec", namespaces["actor0"][0], sys.executable, str(probe), ep,
             str(tls), str(tls / "ca.pem"), str(other / "ca.pem")],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert res.returncode == 0, res.stderr[-3000:]
        out = json.loads(res.stdout.strip().splitlines()[-1])
        assert out["no_cert"] and out["plain_tcp"] and out["other_ca"], out
        assert out["learner_got"] == ["dextairity/acl/transitions/actor-1"], out
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(60)
            except subprocess.TimeoutExpired:
                p.kill()
