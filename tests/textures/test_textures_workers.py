"""Texture worker processes get their backend explicitly (no module state): each builds it once from the spec
it is given, and a backend that cannot be built fails every task of that worker with the reason."""
from __future__ import annotations

from textures.augment import _run_in_processes


class _Bar:
    def __init__(self):
        self.n = 0

    def update(self, k: int) -> None:
        self.n += k


def test_a_backend_that_cannot_be_built_fails_each_task_with_the_reason():
    tasks = [{"key": f"v{i}"} for i in range(3)]
    got, bar = {}, _Bar()
    _run_in_processes(tasks, ("no-such-backend", {}, 64), 2, lambda k, e, err: got.update({k: (e, err)}), bar)
    assert sorted(got) == ["v0", "v1", "v2"] and bar.n == 3
    assert all(e is None and "texture backend 'no-such-backend'" in err for e, err in got.values())
