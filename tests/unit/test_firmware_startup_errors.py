"""A start-up that fails says why, even when closing after it fails too (firmware.__main__,
firmware.runtime.process.run_firmware): a 32-robot realtime start once reported only zenoh's
"close operation timed out!", the close in the clean-up having replaced the error that ended it."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import pytest
import zenoh

import firmware.__main__ as firmware_main
import firmware.runtime.config as config
from firmware.runtime import process
from firmware.runtime.exits import EXIT_STARTUP

WHY = "robots [20, 24] did not appear on zenoh within 20.0 s"


class _FailingStart:
    """A firmware whose start fails, and whose close then fails as a zenoh session's can."""

    closed = 0

    def __init__(self, cfg: Any) -> None:
        self.stats = SimpleNamespace(fault=None)

    def stop(self) -> None:
        pass

    def start(self) -> None:
        raise RuntimeError(WHY)

    def close(self) -> None:
        _FailingStart.closed += 1
        raise zenoh.ZError("close operation timed out!")


@pytest.fixture
def failing(monkeypatch: pytest.MonkeyPatch) -> None:
    _FailingStart.closed = 0
    monkeypatch.setattr(process, "Firmware", _FailingStart)
    monkeypatch.setattr(config, "load", lambda path: SimpleNamespace())


def test_the_error_that_ended_start_up_is_the_one_raised(failing: None, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(RuntimeError, match="did not appear on zenoh"):
        process.run_firmware(SimpleNamespace())  # type: ignore[arg-type]
    assert _FailingStart.closed == 1  # it still closed what it had opened
    assert "closing after the error below failed too: ZError: close operation timed out!" in capsys.readouterr().err


def test_the_process_exits_with_its_start_up_code_and_one_line_of_why(failing: None, capsys: pytest.CaptureFixture[str]) -> None:
    assert firmware_main.main(["--config", "robot.json"]) == EXIT_STARTUP
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"error: {WHY}"  # the last line, which the bench shows as the failure


def test_a_drive_that_does_not_answer_over_sdo_is_named() -> None:
    """canopen's SDO errors are not RuntimeErrors: one from a drive's configuration left the
    firmware with a traceback ending in "No SDO response received", naming no drive."""
    from canopen.sdo.exceptions import SdoCommunicationError

    from firmware.io.drive_master import DriveError, DriveMaster

    class Drive(DriveMaster):  # the real bring_up, over a drive that answers or does not
        def __init__(self, node_id: int, answers: bool) -> None:
            self.node_id = node_id
            self.answers = answers

        def configure(self, *_: int) -> None:
            if not self.answers:
                raise SdoCommunicationError("No SDO response received")

        def start(self) -> None:
            pass

    fw = SimpleNamespace(
        cfg=SimpleNamespace(
            loop=SimpleNamespace(startup_timeout_s=1.0), drives=SimpleNamespace(accel_counts_s2=1, heartbeat_ms=50)
        ),
        link=SimpleNamespace(wait_alive=lambda ids, timeout: True),
        others=[],
        left=Drive(1, answers=True),
        right=Drive(2, answers=False),
        _open_writer=lambda: None,  # the statistics writer: none here
    )
    with pytest.raises(DriveError, match=r"^right drive \(node 2\) over SDO: No SDO response received$"):
        process.Firmware.start(fw)  # type: ignore[arg-type]


def test_the_start_up_collection_runs_before_the_loop_is_real_time(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The full collection after start-up (about 30 ms) must not run at the loop's FIFO
    priority: there it held the CPU from the firmwares already ticking at that priority, whose
    first ticks then started 8-35 ms late. It runs first; the priority comes just before the
    first tick."""
    order: list[str] = []

    class _Runs:
        def __init__(self, cfg: Any) -> None:
            self.stats = SimpleNamespace(fault=None)

        def stop(self) -> None:
            pass

        def start(self) -> None:
            order.append("start")

        def run(self) -> None:
            order.append("loop")

        def close(self) -> None:
            order.append("close")

    monkeypatch.setattr(process, "Firmware", _Runs)
    monkeypatch.setattr(process.gc, "collect", lambda *a: order.append("collect") or 0)
    monkeypatch.setattr(process.gc, "freeze", lambda: order.append("freeze"))
    monkeypatch.setattr(process, "set_all_threads_realtime", lambda prio: order.append(f"real-time {prio}") or True)
    monkeypatch.setattr(process, "lock_memory", lambda: order.append("lock") or True)
    cfg = SimpleNamespace(loop=SimpleNamespace(rt_priority=20), robot=SimpleNamespace(id=3))
    assert process.run_firmware(cfg) == 0  # type: ignore[arg-type]
    assert order == ["start", "collect", "freeze", "real-time 20", "lock", "loop", "close"]
    assert '"ready": true' in capsys.readouterr().out
