"""A local S3 server for tests: moto in server mode on loopback, started by a fixture and stopped after.

    (the fixture is tests/conftest.py's: one server for the session)

    def test_x(s3_server):
        url = s3_server.bucket("ds")          # a fresh bucket: "s3://ds-<n>"

The fixture sets ``AWS_ENDPOINT_URL``, test credentials and a temporary ``FPSYNTH_REMOTE_CACHE`` in this
process's environment for the session (so child processes, Ray nodes started after it and torchrun ranks reach
the same server and cache there) and puts them back after.
"""
from __future__ import annotations

import itertools
import os
import socket
import subprocess
import sys
import time
import urllib.request

import pytest

HOST = "127.0.0.1"


def free_port(host: str = HOST) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


class S3Server:
    def __init__(self, endpoint: str):
        self.endpoint = endpoint
        self._n = itertools.count()

    def bucket(self, name: str) -> str:
        """A new empty bucket, as ``s3://name-<n>``."""
        import s3fs

        bucket = f"{name}-{next(self._n)}"
        s3fs.S3FileSystem(use_listings_cache=False).mkdir(bucket)
        return f"s3://{bucket}"

    def upload_folder(self, src, url: str) -> None:
        """Copy a local folder to ``url`` (test data, as a user would with ``aws s3 sync``)."""
        import s3fs

        s3fs.S3FileSystem(use_listings_cache=False).put(str(src).rstrip("/") + "/", url[len("s3://"):],
                                                         recursive=True)

    def keys(self, url: str) -> list[str]:
        """Every key under ``url`` (relative to it)."""
        import s3fs

        root = url[len("s3://"):].rstrip("/")
        return sorted(k[len(root) + 1:] for k in s3fs.S3FileSystem(use_listings_cache=False).find(root))

    def download_folder(self, url: str, dest) -> None:
        import s3fs

        s3fs.S3FileSystem(use_listings_cache=False).get(url[len("s3://"):].rstrip("/") + "/", str(dest),
                                                         recursive=True)


@pytest.fixture(scope="session")
def s3_server(tmp_path_factory):
    pytest.importorskip("s3fs", reason="s3fs not installed (pip install -e '.[cloud]')")
    pytest.importorskip("moto", reason="moto not installed, the tests' local S3 server (pip install -e '.[dev]')")
    port = free_port(HOST)
    log = open(tmp_path_factory.mktemp("moto") / "moto.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", HOST, "-p", str(port)], stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)
    endpoint = f"http://{HOST}:{port}"
    env = {"AWS_ENDPOINT_URL": endpoint, "AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing",
           "AWS_DEFAULT_REGION": "us-east-1",
           "FPSYNTH_REMOTE_CACHE": str(tmp_path_factory.mktemp("remote_cache"))}  # not the user's ~/.cache
    saved = {k: os.environ.get(k) for k in env}
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                urllib.request.urlopen(endpoint, timeout=2).read()
                break
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"moto server did not start (exit {proc.poll()})")
                time.sleep(0.3)
        os.environ.update(env)
        yield S3Server(endpoint)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()
