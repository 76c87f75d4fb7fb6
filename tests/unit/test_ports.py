"""Ports for a run's children (hil.net.ports): chosen free, and leased so that two benches on one
machine, choosing before either's children bind, never choose alike."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.net import ports

_CHOOSE = (
    "import sys, pathlib; from hil.net import ports; ports.LEASES = pathlib.Path(sys.argv[1]); "
    "print(*ports.free_ports(int(sys.argv[2])))"
)


def _choose_in_a_process_of_its_own(leases: Path, n: int) -> set[int]:
    out = subprocess.run([sys.executable, "-c", _CHOOSE, str(leases), str(n)], capture_output=True, text=True, check=True)
    return set(map(int, out.stdout.split()))


def test_two_benches_choosing_before_either_binds_never_choose_alike(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # 600 of about 12 000 ports each: without the leases two such choices share ~30 ports.
    leases = tmp_path / "leases.json"
    monkeypatch.setattr(ports, "LEASES", leases)
    mine = set(ports.free_ports(600))
    theirs = _choose_in_a_process_of_its_own(leases, 600)  # exits at once: its leases lapse with it
    assert len(mine) == len(theirs) == 600 and not mine & theirs
    assert {int(p) for p in json.loads(leases.read_text())} == mine | theirs
    with ports._leases() as live:
        assert set(live) == mine  # the next choice drops the gone process's leases
    lo, _ = ports._ephemeral_range()
    assert all(max(1024, lo - 12_000) <= p < lo for p in mine | theirs)


def test_a_lease_lapses_with_its_process_or_its_age(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    leases = tmp_path / "leases.json"
    monkeypatch.setattr(ports, "LEASES", leases)
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        now = time.time()
        leases.write_text(json.dumps({"20001": [sleeper.pid, now], "20002": [sleeper.pid, now - ports.LEASE_S - 1],
                                      "20003": [2**22 + 1, now]}))  # fmt: skip
        with ports._leases() as live:
            assert set(live) == {20001}  # alive and young; too old; a pid that cannot exist
    finally:
        sleeper.kill()
        sleeper.wait()
    with ports._leases() as live:
        assert live == {}  # its process is gone


def test_a_torn_lease_file_or_one_that_cannot_be_written_leaves_the_bind_check(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:  # fmt: skip
    monkeypatch.setattr(ports, "LEASES", tmp_path / "leases.json")
    ports.LEASES.write_text('{"2000')
    assert len(ports.free_ports(3)) == 3 and len(json.loads(ports.LEASES.read_text())) == 3
    monkeypatch.setattr(ports, "LEASES", tmp_path / "no such folder" / "leases.json")
    assert len(set(ports.free_ports(3))) == 3


def test_more_ports_than_the_range_has_is_an_error_not_a_hang(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(ports, "LEASES", tmp_path / "leases.json")
    with pytest.raises(RuntimeError, match="ports asked for"):
        ports.free_ports(20_000)
    assert os.path.getsize(ports.LEASES) <= 2  # nothing leased
