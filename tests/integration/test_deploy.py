"""The multi-host deployment on one machine: a router, a learner and two actors in separate
Linux network namespaces joined by a bridge, talking only through the router."""

from __future__ import annotations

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
