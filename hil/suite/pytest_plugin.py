"""The pytest plugin installed with the package (entry point ``pytest11``: ``consensus_fleet``):
a user's own tests start a scenario on the HIL fleet and assert on what it did, in Python.

    def test_square_holds(fleet_run):
        run = fleet_run("square", duration=20, overrides={"robots.4.gains.speed_mps": 0.8})
        assert run.exit_code == 0
        assert run.metrics["collisions"] == 0
        assert run.trajectory(1)["x_m"][-1] > 20

The run is ``fleet run`` in a child process, as a user starts it: lockstep, on vcan where the
machine has SocketCAN (and the links, or root to make them), on cfloop otherwise;
``--fleet-transport`` forces one. ``fleet_run.start(...)`` starts it in the background for a test
that acts while it runs. Teardown stops every run the test started (SIGINT: the bench stops its
processes and closes its buses) and deletes the vcan links it made; a failing test's report names
each run directory. Under pytest-xdist the runs on cfloop are apart by their run tags; runs on
SocketCAN share the machine's vcan links, so they take turns on them (an flock on a file: it goes
with the process holding it, whatever becomes of the test).
"""

from __future__ import annotations

import csv
import fcntl
import json
import os
import signal
import subprocess
import sys
import tempfile
from collections.abc import Generator, Iterator
from pathlib import Path
from typing import IO, Any

import pytest

TRANSPORTS = ("auto", "socketcan", "loopback")
STOP_TIMEOUT_S = 60.0  # SIGINT, then this long for the bench to stop its processes, then SIGKILL
LEASE = Path(tempfile.gettempdir()) / "consensus-fleet-vcan.lock"  # the machine's vcan links, one run at a time


def pytest_addoption(parser: pytest.Parser) -> None:
    g = parser.getgroup("consensus-fleet")
    g.addoption("--fleet-transport", choices=TRANSPORTS, default="auto",
                help="the fleet_run fixture's CAN buses: vcan where the machine has SocketCAN, else cfloop (auto)")  # fmt: skip
    g.addoption("--fleet-clock", choices=("lockstep", "realtime"), default="lockstep",
                help="the fleet_run fixture's clock (default lockstep: the same run at any speed)")  # fmt: skip


class FleetRun:
    """One finished (or running) ``fleet run``: its directory and what it wrote."""

    def __init__(self, run_dir: Path, proc: subprocess.Popen[bytes], log: Path) -> None:
        self.run_dir, self.proc, self.log = run_dir, proc, log

    @property
    def exit_code(self) -> int | None:
        return self.proc.poll()

    def wait(self, timeout: float | None = 900.0) -> FleetRun:
        self.proc.wait(timeout=timeout)
        return self

    @property
    def report(self) -> dict[str, Any]:
        """report.json (docs/output-files.md); {} if the run wrote none."""
        try:
            rep: dict[str, Any] = json.loads((self.run_dir / "report.json").read_text())
            return rep
        except (OSError, ValueError):
            return {}

    @property
    def metrics(self) -> dict[str, Any]:
        m: dict[str, Any] = self.report.get("metrics", {})
        return m

    @property
    def checks(self) -> dict[str, Any]:
        """report.json "checks": the scenario's own acceptance checks, judged."""
        c: dict[str, Any] = self.report.get("checks", {})
        return c

    def trajectory(self, robot: int) -> dict[str, list[float]]:
        """One robot's ground truth from trajectories.csv, column by column (t_s, x_m, y_m,
        heading_rad, v_mps, omega_rps)."""
        cols: dict[str, list[float]] = {}
        with (self.run_dir / "trajectories.csv").open() as f:
            for row in csv.DictReader(f):
                if int(row["robot_id"]) == robot:
                    for k, v in row.items():
                        if k != "robot_id":
                            cols.setdefault(k, []).append(float(v))
        if not cols:
            raise KeyError(f"no robot {robot} in {self.run_dir / 'trajectories.csv'}")
        return cols

    @property
    def can_logs(self) -> dict[int, Path]:
        """Each robot's candump log (``can.LogReader`` reads it)."""
        return {int(p.stem.removeprefix("robot")): p for p in sorted((self.run_dir / "can").glob("robot*.log"))}

    def output_tail(self, lines: int = 40) -> str:
        """The end of ``fleet run``'s own output (its failure, the last progress lines)."""
        from hil.suite.runner import tail

        return tail(self.log, lines)

    def stop(self) -> None:
        """SIGINT (as Ctrl-C): the bench stops its processes and writes what it has; SIGKILL if
        it has not ended within STOP_TIMEOUT_S (the bench's reaper then cleans up after it)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


class FleetRunner:
    """The ``fleet_run`` fixture: call it to run a scenario to its end, ``start`` to run it in
    the background."""

    def __init__(self, base: Path, transport: str, clock: str) -> None:
        self.base, self.transport, self.clock = base, transport, clock
        self.runs: list[FleetRun] = []
        self._lease: IO[str] | None = None
        self._made_links: list[str] = []

    def __call__(self, scenario: str, **kw: Any) -> FleetRun:
        timeout = kw.pop("timeout", 900.0)
        run = self.start(scenario, **kw)
        try:
            return run.wait(timeout)
        finally:
            run.stop()
            if all(r.exit_code is not None for r in self.runs):  # a start()ed run may still be on the links
                self._finish()

    def start(self, scenario: str, *, duration: float | None = None, overrides: dict[str, Any] | None = None,
              compare: bool = False, args: tuple[str, ...] = ()) -> FleetRun:  # fmt: skip
        """``fleet run SCENARIO`` started: a built-in name or a file; ``overrides``: dotted paths
        into the scenario's document (``robots.2.gains.alpha``, ``network.loss``, as a sweep
        file's); ``args``: more of fleet run's own options."""
        from hil.experiment.doc_paths import assign
        from hil.scenario import document, parse

        k = len(self.runs)
        run_dir = self.base / f"run{k}"
        run_dir.mkdir(parents=True)
        arg = scenario
        if overrides:
            import tomli_w

            doc, name = document(scenario)
            for path, value in overrides.items():
                assign(doc, path, value)
            parse(doc, name)  # a bad override fails here, naming the field, before anything starts
            arg = str(run_dir / f"{name}.toml")
            Path(arg).write_text(tomli_w.dumps(doc))
        transport = self._transport(scenario if not overrides else arg)
        argv = [sys.executable, "-m", "hil.cli", "run", arg, "--out", str(run_dir), "--clock", self.clock,
                "--transport", transport, "--gcs", "none", *args]  # fmt: skip
        if duration is not None:
            argv += ["--duration", str(duration)]
        if compare:
            argv.append("--compare")
        log = run_dir / "fleet-run.log"
        with log.open("wb") as f:
            proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=f, stderr=subprocess.STDOUT,
                                    start_new_session=True)  # fmt: skip
        run = FleetRun(run_dir, proc, log)
        self.runs.append(run)
        return run

    def _transport(self, scenario: str) -> str:
        """socketcan or loopback for this run; on SocketCAN, the lease on the vcan links taken
        and the links there (made, and deleted at teardown, where they were not)."""
        from hil.canbus.buses import VCAN_PREFIX, BusError, kernel_has_socketcan, link_exists, vcan_up
        from hil.scenario import load

        want = self.transport
        if want == "auto":
            want = "socketcan" if kernel_has_socketcan() and (os.geteuid() == 0 or link_exists(f"{VCAN_PREFIX}0")) else "loopback"
        if want == "loopback":
            return want
        n = len(load(scenario).robots)
        if self._lease is None:  # held until the test's runs are done with the links: no second lock
            self._lease = LEASE.open("a")
            fcntl.flock(self._lease, fcntl.LOCK_EX)
        missing = [f"{VCAN_PREFIX}{i}" for i in range(n) if not link_exists(f"{VCAN_PREFIX}{i}")]
        try:
            self._made_links += vcan_up(n) if missing else []
        except BusError:
            if self.transport == "socketcan":
                raise
            return "loopback"  # auto: no vcan module here, or no right to make the links
        return want

    def _finish(self) -> None:
        """The vcan links this runner made deleted, then the lease let go (in that order: the
        next run's owner finds the machine as it was)."""
        if self._made_links:
            from hil.canbus.buses import vcan_down

            vcan_down(self._made_links)
            self._made_links = []
        if self._lease is not None:
            self._lease.close()  # the flock goes with it
            self._lease = None

    def close(self) -> None:
        for run in self.runs:
            run.stop()
        self._finish()


@pytest.fixture
def fleet_run(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[FleetRunner]:
    """Runs scenarios on the HIL fleet for this test (the module's docstring); everything it
    started is stopped at teardown."""
    runner = FleetRunner(tmp_path, request.config.getoption("fleet_transport"), request.config.getoption("fleet_clock"))
    request.node._consensus_fleet_runner = runner
    try:
        yield runner
    finally:
        runner.close()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(
    item: pytest.Item, call: pytest.CallInfo[None]
) -> Generator[None, pytest.TestReport, pytest.TestReport]:
    """A failing test's report names each run directory it made (and JUnit gets them as properties)."""
    report = yield
    runner = getattr(item, "_consensus_fleet_runner", None)
    if runner is not None and runner.runs and report.when == "call":
        dirs = [str(r.run_dir) for r in runner.runs]
        for d in dirs:
            if ("fleet_run_dir", d) not in item.user_properties:
                item.user_properties.append(("fleet_run_dir", d))
        if report.failed:
            text = "\n".join(f"run directory: {d}" for d in dirs)
            report.sections.append(("consensus-fleet runs", text))
    return report
