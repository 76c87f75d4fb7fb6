"""What ``fleet run`` shows while the fleet runs: on a terminal a live table (robot_sim's time,
speed and formation error, the live view's URL, the latest events, each firmware's tick,
overruns and fault); otherwise (CI, a log file) a line a second, and each event the moment the
bench hears of it."""

from __future__ import annotations

import time

from rich.table import Table

from hil.cli.common import err
from hil.run import fleet_run
from hil.scenario import Scenario

LOG_EVERY_S = 1.0  # the progress lines' interval when the output is not a terminal


class RunView:
    def __init__(self, sc: Scenario, live_url: str | None = None) -> None:
        self.sc = sc
        self.live_url = live_url  # the URL a viewer here reaches (the host's, for a run in the VM)
        self.t0 = time.perf_counter()
        self._last_line = 0.0
        self._told_url = False
        self._events_told = 0

    def shown_url(self, bench: fleet_run.Bench) -> str | None:
        return bench.live_url and (self.live_url or bench.live_url)

    def table(self, bench: fleet_run.Bench) -> Table:
        sc = self.sc
        zenoh_sec = "[bold red]INSECURE zenoh[/]" if bench.insecure else "zenoh mTLS + ACL"
        t = Table(title=f"{sc.name} on the HIL fleet ({bench.clock}, {bench.transport}, {zenoh_sec})")
        t.add_column("process")
        t.add_column("status")
        prog = bench.sim_progress()
        if prog is not None:
            fe = fleet_run.formation_error_now(sc, prog)
            rate = prog["t"] / max(time.perf_counter() - self.t0, 1e-9)
            t.add_row(
                "robot_sim",
                f"t = {prog['t']:.2f} / {sc.duration_s:g} s ({rate:.2f}x real time), "
                f"formation error {'-' if fe is None else f'{fe:.3f} m'}, collisions {prog['collisions']}",
            )
        if url := self.shown_url(bench):
            t.add_row("live view", url)
        for e in list(bench.events)[-4:]:
            t.add_row("[bold red]event[/]", e)
        for c in bench.firmwares:
            last = c.marks.get("tick", {})
            health = "running" if c.proc.poll() is None else f"exited {c.proc.returncode}"
            if last:
                health += f", tick {last['tick']}, overruns {last['overruns']}, fault {last.get('fault') or 'none'}"
            t.add_row(c.name, health)
        return t

    def lines(self, bench: fleet_run.Bench) -> None:
        name = self.sc.name
        if (url := self.shown_url(bench)) and not self._told_url:
            self._told_url = True
            err.print(f"live view: {url} (Foxglove / Lichtblick: Open connection)", highlight=False)
        events = list(bench.events)  # a bounded deque: when it has dropped old ones, say them all
        for e in events[self._events_told :] if len(events) >= self._events_told else events:
            err.print(f"{name}: {e}", highlight=False)
        self._events_told = len(events)
        prog = bench.sim_progress()
        if prog is None or time.perf_counter() - self._last_line < LOG_EVERY_S:
            return
        self._last_line = time.perf_counter()
        insecure = ", INSECURE zenoh" if bench.insecure else ""
        faults = f", robots in fault {sorted(bench.faults_seen)}" if bench.faults_seen else ""
        err.print(f"{name}: t = {prog['t']:.2f} / {self.sc.duration_s:g} s, collisions {prog['collisions']}{faults}{insecure}",
                  highlight=False)  # fmt: skip
