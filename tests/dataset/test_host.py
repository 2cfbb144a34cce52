"""The one core count (dataset.host.usable_cores): the affinity mask, not the machine's cores."""
import os

from dataset import host


def test_usable_cores_follow_the_affinity_mask(monkeypatch):
    monkeypatch.setattr(host.os, "sched_getaffinity", lambda pid: {3}, raising=False)
    monkeypatch.setattr(host.os, "cpu_count", lambda: 64)
    assert host.usable_cores() == 1


def test_usable_cores_without_affinity_are_the_machines(monkeypatch):
    if hasattr(os, "sched_getaffinity"):
        monkeypatch.delattr(host.os, "sched_getaffinity")
    monkeypatch.setattr(host.os, "cpu_count", lambda: 6)
    assert host.usable_cores() == 6
    monkeypatch.setattr(host.os, "cpu_count", lambda: None)
    assert host.usable_cores() == 1
