"""A Ray cluster of several nodes on this machine, started the way a user starts one (``ray start``), for tests.

    with RayCluster(nodes=2, tmp=tmp_path) as cluster:
        generate.py --ray cluster.address ...
        cluster.stop_node(1)                      # the second node is lost (SIGKILL to all its processes)

Each node is one ``ray start --block`` process in a session of its own, so that stopping a node (or the
cluster, whatever happened in the test) is a signal to that process group and touches no other Ray on the
machine (``ray stop`` would stop every Ray instance of the user). Loopback only: node ``i`` has the IP
``127.0.0.{2 + i}`` (Ray turns ``127.0.0.1`` into the machine's outward address), every port is a free one
picked here, no dashboard, no usage statistics. (Ray 2.49's raylets, GCS and workers still listen on every
interface for a node IP other than 127.0.0.1; every connection they make is to these loopback addresses.)

Ray 2.49 keeps every node's session files in the head's ``--temp-dir`` (``temp_dir is only configurable from
a head node``), so that is the one temporary folder given, and there each ``ray start`` records its node's IP
in the one ``node_ip_address.json``, where a driver on this machine looks up which node to attach to. On a
real cluster each machine has its own; here the head's IP is put back after every other node starts, so that
drivers attach to the head, as they do when they run on the head machine.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
HEAD_IP = "127.0.0.2"
START_TIMEOUT_S = 120.0


def free_port(host: str = HEAD_IP) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def ray_env() -> dict[str, str]:
    """The environment of the nodes and drivers: this checkout importable, no usage statistics sent."""
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                RAY_USAGE_STATS_ENABLED="0", OMP_NUM_THREADS="1")


class RayCluster:
    """``nodes`` Ray nodes of ``cpus`` CPUs each on loopback (module docstring); node 0 is the head."""

    def __init__(self, nodes: int = 2, cpus: int = 1, log_dir: Path | None = None):
        self.cpus = cpus
        self.temp_dir = Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))  # short: Unix socket paths <= 107 chars
        self.log_dir = Path(log_dir or self.temp_dir)
        self.port = free_port()
        self.address = f"{HEAD_IP}:{self.port}"
        self.procs: list[subprocess.Popen] = []
        self.node_ids: list[str] = []
        try:
            for i in range(nodes):
                self._start_node(i)
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> "RayCluster":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _start_node(self, i: int) -> None:
        common = ["--block", "--num-cpus", str(self.cpus), "--node-ip-address", f"127.0.0.{2 + i}",
                  "--dashboard-agent-listen-port", str(free_port()), "--metrics-export-port", str(free_port()),
                  "--runtime-env-agent-port", str(free_port())]
        if i == 0:
            args = ["--head", "--port", str(self.port), "--temp-dir", str(self.temp_dir), "--include-dashboard",
                    "false", "--disable-usage-stats", "--ray-client-server-port", str(free_port())]
        else:
            args = ["--address", self.address]
        log = open(self.log_dir / f"ray_node{i}.log", "w")
        ray_cli = Path(sys.executable).with_name("ray")
        tmp = self.temp_dir / f"tmp{i}"  # the node's TMPDIR: the scratch of a task lost with its node goes with close()
        tmp.mkdir()
        self.procs.append(subprocess.Popen([str(ray_cli), "start", *args, *common], stdout=log,
                                           stderr=subprocess.STDOUT, env=dict(ray_env(), TMPDIR=str(tmp)),
                                           start_new_session=True))
        log.close()
        self.node_ids.append(self._wait_for_nodes(i + 1))
        if i > 0:  # drivers on this machine attach to the head (module docstring)
            (self.temp_dir / "session_latest" / "node_ip_address.json").write_text(
                json.dumps({"node_ip_address": HEAD_IP}))

    def alive_nodes(self) -> list[str]:
        """Ids of the nodes the cluster sees alive (a short-lived driver asks it)."""
        probe = ("import json, ray; ray.init(address=%r, logging_level='error'); "
                 "print('NODES ' + json.dumps([n['NodeID'] for n in ray.nodes() if n['Alive']]))" % self.address)
        done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=ray_env(),
                              timeout=START_TIMEOUT_S)
        for line in done.stdout.splitlines():
            if line.startswith("NODES "):
                return json.loads(line[6:])
        return []

    def _wait_for_nodes(self, n: int) -> str:
        """The id of the node that made the cluster ``n`` nodes strong, once it is."""
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.procs[-1].poll() is not None:
                raise RuntimeError(f"ray start of node {n - 1} exited with {self.procs[-1].returncode}: "
                                   f"{(self.log_dir / f'ray_node{n - 1}.log').read_text()[-3000:]}")
            alive = self.alive_nodes()
            new = [x for x in alive if x not in self.node_ids]
            if len(alive) >= n and new:
                return new[0]
            time.sleep(1.0)
        raise TimeoutError(f"the Ray cluster at {self.address} did not reach {n} nodes in {START_TIMEOUT_S:.0f} s")

    def stop_node(self, i: int) -> None:
        """Lose node ``i``: SIGKILL to its whole process group (its raylet, its workers)."""
        proc = self.procs[i]
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()

    def close(self) -> None:
        """Stop every node (SIGTERM to each node's group, then SIGKILL) and remove the temporary folder (the
        nodes' TMPDIRs with it: their tasks' scratch folders, and those of scene workers that outlived them)."""
        for proc in reversed(self.procs):
            try:
                os.killpg(proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        for proc in reversed(self.procs):
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                pass
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait()
        import shutil

        shutil.rmtree(self.temp_dir, ignore_errors=True)
