"""Shared test configuration: the markers, and a guard that no process a test started outlives it."""

import os
from collections.abc import Iterator
from pathlib import Path

import pytest


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "fleet: starts real bench processes (robot_sim, firmware)")
    config.addinivalue_line("markers", "vcan: needs SocketCAN vcan links (run in the QEMU VM where the host has none)")


def _children() -> set[int]:
    """Pids whose parent is this test process (from /proc: no extra dependency)."""
    me = os.getpid()
    out = set()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == me:
            out.add(int(d.name))
    return out


@pytest.fixture(autouse=True)
def no_leftover_processes() -> Iterator[None]:
    before = _children()
    yield
    left = _children() - before
    alive = []
    for pid in left:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            alive.append(pid)
    assert not alive, f"processes left running by the test: {alive}"
