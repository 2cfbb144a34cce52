"""Dataset locations behind URLs (``dataset.storage``): what a user sees without the package a protocol needs."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_an_s3_url_without_s3fs_is_a_user_error_naming_the_extra():
    """In a fresh interpreter where s3fs cannot be imported (fsspec caches a protocol's class once loaded)."""
    probe = ("import sys; sys.modules['s3fs'] = None\n"
             "from dataset.storage import MissingBackend, read_bytes\n"
             "from geometry.errors import UserError\n"
             "try:\n    read_bytes('s3://bucket/ds/dataset.json')\n"
             "except MissingBackend as exc:\n"
             "    assert isinstance(exc, UserError) and isinstance(exc, ImportError)\n"
             "    print('MESSAGE', exc); print('HINT', exc.hint)\n")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    lines = dict(line.split(" ", 1) for line in done.stdout.splitlines() if line.startswith(("MESSAGE", "HINT")))
    assert lines["MESSAGE"].startswith("s3://bucket/ds/dataset.json: ") and "s3fs" in lines["MESSAGE"]
    assert lines["HINT"] == "pip install -e '.[cloud]' (installs s3fs, for s3:// URLs)"
