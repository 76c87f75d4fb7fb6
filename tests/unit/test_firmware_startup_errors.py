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
