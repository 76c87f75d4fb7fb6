"""A recording's files: ``run.mcap`` and, for a run longer than a part, ``run-001.mcap``,
``run-002.mcap`` … after it, each a whole MCAP file of its own (channels, schemas, the run's
metadata, the scenario attached, an index), one after another in sim time.

Why parts: an MCAP writer keeps each chunk's index in memory until it writes the file's summary
at the end, and the recording is flushed (a chunk) twice a sim second, so that a killed run
leaves a readable file: about 1 KiB of index a flush, 7 MiB an hour, without bound in one file.
A part holds SPLIT_EVERY_S of sim time, so the recorder's memory is bounded by one part's index,
as rosbag2's ``--max-bag-duration`` bounds a bag's.
"""

from __future__ import annotations

import os
from pathlib import Path

SPLIT_EVERY_S = 600.0  # sim seconds a part: ten minutes, ~1.2 MiB of index at most in the writer


def part_path(first: Path, i: int) -> Path:
    """Part i of the recording whose first file is ``first`` (part 0 is ``first`` itself)."""
    if i == 0:
        return first
    stem = first.name.removesuffix(".mcap")
    return first.with_name(f"{stem}-{i:03d}.mcap")


def parts(first: Path) -> list[Path]:
    """The recording's files in order: ``first`` and every part after it that exists."""
    found = [first] if first.exists() else []
    while found and (nxt := part_path(first, len(found))).exists():
        found.append(nxt)
    return found


def replace_parts(src_first: Path, dest_first: Path) -> list[Path]:
    """Move a recording written elsewhere (the reaper's rewrite) over the one at ``dest_first``,
    part by part, each in one step; the destination's parts beyond the new last one are removed.
    Returns the new parts."""
    new = parts(src_first)
    moved = []
    for i, p in enumerate(new):
        os.replace(p, dest := part_path(dest_first, i))
        moved.append(dest)
    i = len(new)
    while (stale := part_path(dest_first, i)).exists():
        stale.unlink()
        i += 1
    return moved
