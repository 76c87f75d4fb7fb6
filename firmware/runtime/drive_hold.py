"""A drive's heartbeat silence in real time: the robot is held (both wheels at zero, the law not
run), then either the drive comes back having never lost control, and the robot goes on, or it
does not within HOLD_S, and the silence is a fault (docs/architecture.md §10.3).

Why not a fault at once: a silence has two causes that the consumer cannot tell apart at the
moment it expires. The drive may be gone (power, cable, a reboot), or its heartbeats may only be
late while it still takes every RPDO (on this bench: its emulator's vCPU frozen by the host for
0.1-0.5 s, with the firmware running on the other vCPU; the host booked none of it as steal).
What comes back tells them apart: a drive that rebooted is not OPERATIONAL, and one that missed
RPDOs has tripped its own RPDO watchdog (EMCY 0x8250, out of operation enabled), both faults.
Only a drive that is back OPERATIONAL, with a fresh TPDO showing operation enabled and no EMCY, is
released, and at most RELEASES_MAX times a minute. The wheels are at zero from the moment the
silence expires, as with a fault, so the hold costs nothing in safety; a drive that is gone is
latched at most HOLD_S later than before.
Bounded: the last HOLDS_KEPT holds are kept, with counts; what began or ended since the caller
last asked (take_news) is at most a hold's start and end per drive."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

HOLD_S = 1.0  # how long a silent drive may take to come back before its silence is a fault
HOLDS_KEPT = 10
# A drive that keeps falling silent and coming back (a loose connector) is not held forever: once
# it has been released RELEASES_MAX times within RELEASES_WINDOW_S, its next silence is a fault.
RELEASES_MAX = 3
RELEASES_WINDOW_S = 60.0


@dataclass
class _Hold:
    drive: str
    t_s: float  # when the silence expired (control time)
    silent_s: float  # the silence then
    tpdos_at_start: int  # a release needs a TPDO newer than the hold


class DriveHolds:
    """Every drive's hold, if any; pure (the caller passes the time and what the drive shows)."""

    def __init__(self) -> None:
        self._open: dict[str, _Hold] = {}
        self.total = 0
        self.released = 0
        self.longest_s = 0.0
        self.last: deque[dict[str, object]] = deque(maxlen=HOLDS_KEPT)
        self._releases: dict[str, deque[float]] = {}  # per drive, its latest release times
        self._news: list[dict[str, object]] = []  # begun and ended since take_news: for the bench's progress line

    @property
    def holding(self) -> str | None:
        """Why the robot is held (for the tick: wheels at zero, no law), None when it is not."""
        if not self._open:
            return None
        h = next(iter(self._open.values()))
        return f"{h.drive} drive silent, held: no heartbeat for {h.silent_s:.2f} s"

    def silent(self, drive: str, t_s: float, silent_s: float, tpdos: int) -> bool:
        """The drive has been silent ``silent_s`` at ``t_s``, past the consumer's time: its hold
        begins, or goes on. True while the hold lasts, False once it has lasted HOLD_S (the
        caller latches the fault)."""
        h = self._open.get(drive)
        if h is None:
            self._open[drive] = h = _Hold(drive, t_s, silent_s, tpdos)
            self.total += 1
            self._news.append({"drive": drive, "t_s": round(t_s, 3), "silent_s": round(silent_s, 3), "outcome": "held"})
            recent = self._releases.get(drive, deque())
            if len(recent) == RELEASES_MAX and t_s - recent[0] < RELEASES_WINDOW_S:
                self._close(h, t_s, "fault: released too often")
                return False
        if t_s - h.t_s < HOLD_S:
            return True
        self._close(h, t_s, "fault")
        return False

    def heard(self, drive: str, t_s: float, tpdos: int) -> None:
        """The drive's heartbeat is back, and it is healthy (OPERATIONAL, operation enabled, no
        EMCY: the caller latches anything else). Released once a TPDO newer than the hold has
        shown that: the statusword before the silence vouches for nothing."""
        h = self._open.get(drive)
        if h is not None and tpdos > h.tpdos_at_start:
            self._close(h, t_s, "released")
            self.released += 1
            self._releases.setdefault(drive, deque(maxlen=RELEASES_MAX)).append(t_s)

    def _close(self, h: _Hold, t_s: float, outcome: str) -> None:
        del self._open[h.drive]
        held = t_s - h.t_s
        self.longest_s = max(self.longest_s, held)
        self.last.append({"drive": h.drive, "t_s": round(h.t_s, 3), "silent_s": round(h.silent_s, 3),
                          "held_s": round(held, 3), "outcome": outcome})  # fmt: skip
        self._news.append(self.last[-1])

    def take_news(self) -> list[dict[str, object]]:
        """The holds begun ("held") and ended (their outcome) since the last call; empty on
        almost every tick."""
        news, self._news = self._news, []
        return news

    def summary(self) -> dict[str, object]:
        return {"total": self.total, "released": self.released, "longest_s": round(self.longest_s, 3),
                "last": list(self.last)}  # fmt: skip
