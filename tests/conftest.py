"""Shared test configuration: the markers, a guard that no process a test started outlives it, and
``fleet``: the command as a user runs it (tests/support/fleet_cli.py)."""

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from fleet_cli import fleet as run_fleet


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "fleet: starts real bench processes (robot_sim, firmware)")
    config.addinivalue_line("markers", "vcan: needs SocketCAN vcan links (run in the QEMU VM where the host has none)")
    config.addinivalue_line("markers", "fuzz: decoder property tests, 3 000 cases each, FLEET_FUZZ_EXAMPLES=N (make test, CI)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Without SocketCAN on this kernel the vcan tests are not collected here: test_vcan.py's
    VM test runs them inside a VM that has it (deselected, not skipped: they do run)."""
    from hil.canbus.buses import kernel_has_socketcan

    if kernel_has_socketcan():
        return
    keep = [i for i in items if "vcan" not in i.keywords]
    if len(keep) != len(items):
        config.hook.pytest_deselected(items=[i for i in items if "vcan" in i.keywords])
        items[:] = keep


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


@pytest.fixture
def fleet():  # type: ignore[no-untyped-def]
    """``fleet(*args, timeout=, input=, columns=)``: the ``fleet`` command in its own process, to its end."""
    return run_fleet
