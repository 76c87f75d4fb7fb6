"""What a test's processes may have left: the live processes naming a path on their command line
(every process of a run names its run directory), zombies left out (they are gone, their parent
not yet told)."""

from __future__ import annotations

import os
from pathlib import Path


def alive_naming(text: str) -> list[int]:
    """Pids of the live processes but this one whose command line holds ``text``."""
    found = []
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and int(d.name) != os.getpid() and text.encode() in (d / "cmdline").read_bytes():
                if (d / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
                    found.append(int(d.name))
        except OSError:
            continue
    return found
