"""MAVProxy (the PyPI ground station) against a running fleet, headless: it sees every vehicle,
syncs a vehicle's parameters, gets a command through and downloads the leader's mission. Where
MAVProxy is not installed this is skipped — except in CI, where `make setup` installs it and a
missing MAVProxy is a failure."""

import os
import re
import shutil
import subprocess
import sys
import threading
import time
from dataclasses import fields
from pathlib import Path

import pytest

from firmware.control.controllers.apf import ApfGains
from firmware.gcs.datum import DEFAULT_DATUM, Datum
from hil import scenario
from hil.net.ports import free_ports
from hil.run import fleet_run
from hil.run.options import GcsOptions

pytestmark = pytest.mark.fleet


class Console:
    """MAVProxy's console on pipes: type a line, wait for what it prints."""

    def __init__(self, args: list[str], cwd: Path) -> None:
        self.proc = subprocess.Popen(
            args, cwd=cwd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1
        )
        self.text = ""
        self._lock = threading.Lock()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._lock:
                self.text += line

    def type(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str, timeout: float = 15.0, after: int = 0) -> re.Match[str]:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._lock:
                m = re.compile(pattern).search(self.text, after)
            if m:
                return m
            time.sleep(0.1)
        raise AssertionError(f"MAVProxy never printed {pattern!r}; it printed:\n{self.text[-2000:]}")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.mark.realtime
def test_mavproxy_headless_sees_tunes_and_commands_the_fleet(tmp_path: Path) -> None:
    # beside this interpreter first: the venv's bin/ need not be on PATH (`make test` does not activate it)
    beside = Path(sys.executable).parent / "mavproxy.py"
    exe = str(beside) if beside.exists() else shutil.which("mavproxy.py")
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("mavproxy.py not installed: `make setup` installs it for CI")
        pytest.skip("MAVProxy not installed (make setup installs it)")
    (port,) = free_ports(1)
    sc = scenario.load("mission")
    bench = fleet_run.Bench(sc, "mission", tmp_path / "run", "realtime", "auto", gcs=GcsOptions(f"127.0.0.1:{port}"))
    leader = sc.leader.id + 1  # type: ignore[union-attr]
    con = None
    try:
        bench.start()
        state = tmp_path / "mavproxy"
        state.mkdir()
        con = Console(
            [
                exe,
                f"--master=udpin:127.0.0.1:{port}",
                f"--state-basedir={state}",
                "--default-modules=cmdlong,param,wp,arm,mode,log",
            ],
            state,
        )
        for r in sc.robots:
            con.expect(rf"Detected vehicle {r.id + 1}:1")
        mark = len(con.text)
        con.type(f"vehicle {leader}")
        con.expect(rf"Received {len(fields(ApfGains))} parameters", after=mark)  # the leader's gains
        mark = len(con.text)
        con.type("param show SPEED_MPS")
        assert float(con.expect(r"SPEED_MPS\s+([0-9.]+)", after=mark).group(1)) == pytest.approx(0.8)
        mark = len(con.text)
        con.type("long COMPONENT_ARM_DISARM 0")
        con.expect(r"COMPONENT_ARM_DISARM: ACCEPTED", after=mark)
        con.expect(r"DISARMED", after=mark)
        mark = len(con.text)
        con.type("long DO_SET_MODE 1 0")  # custom mode 0: HOLD
        con.expect(r"DO_SET_MODE: ACCEPTED", after=mark)
        mark = len(con.text)
        con.type("wp list")
        lat, lon = (
            float(x) for x in con.expect(r"16 6 ([0-9.]+) ([0-9.]+)", after=mark).groups()
        )  # NAV_WAYPOINT, relative-alt frame
        east, north = Datum(*DEFAULT_DATUM).to_local(lat, lon)
        assert (east, north) == pytest.approx(sc.waypoints[-1], abs=0.02)  # the leader's route, through the datum
    finally:
        if con is not None:
            con.close()
        bench.stop()
