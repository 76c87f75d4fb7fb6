"""Shared test configuration: the markers, a guard that no process a test started outlives it, and
``fleet``: the command as a user runs it (tests/support/fleet_cli.py)."""

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from fleet_cli import fleet as run_fleet


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "fleet: starts real bench processes (robot_sim, firmware)")
    config.addinivalue_line(
        "markers", "vcan: needs SocketCAN vcan links (tests/vcan: make test runs them in the QEMU VM where the host has none)"
    )
    config.addinivalue_line(
        "markers", "realtime: runs a realtime fleet, which needs the cores to itself (make test: one at a time, after the rest)"
    )
    config.addinivalue_line("markers", "minutes: takes minutes (the VM's); put where an xdist worker begins")
    config.addinivalue_line("markers", "fuzz: decoder property tests, 3 000 cases each, FLEET_FUZZ_EXAMPLES=N (make test, CI)")


@pytest.hookimpl(trylast=True)  # after -m has deselected: the long tests go where the workers begin
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The tests that take minutes go where pytest-xdist's workers begin, so that the rest run
    beside them."""
    _spread_the_long_ones(items)


NO_SOCKETCAN = (
    "needs SocketCAN (vcan), which this kernel does not have: `make test` runs the vcan suite in the "
    "QEMU VM (tests/vcan/suite.py)"
)


def pytest_runtest_setup(item: pytest.Item) -> None:
    """A vcan test where the kernel has no SocketCAN is skipped with the reason, never dropped
    unseen; under CI=true it fails instead: CI runs every vcan test, in the VM (make test)."""
    if "vcan" not in item.keywords:
        return
    from hil.canbus.buses import kernel_has_socketcan

    if not kernel_has_socketcan():
        if os.environ.get("CI") == "true":
            pytest.fail(f"{NO_SOCKETCAN}; under CI=true it must run there, not be skipped", pytrace=False)
        pytest.skip(NO_SOCKETCAN)


def _spread_the_long_ones(items: list[pytest.Item]) -> None:
    """Each test marked `minutes` to the front of a worker's share. pytest-xdist's worksteal hands
    the workers contiguous slices of this list in turn (each the rest divided by the workers left)
    and lets an idle one take from the end of another's, so a long test at the front of a slice
    starts at once and the others run beside it. Without xdist: all at the front. The order is
    the same on every worker, as xdist requires."""
    long = [i for i in items if "minutes" in i.keywords]
    rest = [i for i in items if "minutes" not in i.keywords]
    workers = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
    out: list[pytest.Item] = []
    left = len(items)
    for k in range(workers):
        mine = long[k::workers]
        size = left // (workers - k)
        take = max(0, size - len(mine))
        out += mine + rest[:take]
        rest = rest[take:]
        left -= len(mine) + take
    items[:] = out + rest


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
