"""What a run's files must be for a person who opens them, beyond existing: a plot that shows
something (not a blank or a one-colour canvas), a CSV with its rows, an MCAP file with messages."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from matplotlib import image


def assert_a_plot(path: Path, min_size: tuple[int, int] = (400, 300)) -> None:
    """A PNG of at least min_size (w, h) pixels that draws something: axes, lines, labels."""
    px = image.imread(str(path))
    h, w = px.shape[:2]
    assert w >= min_size[0] and h >= min_size[1], f"{path.name}: {w}x{h} px"
    rgb = px[..., :3].reshape(-1, 3)
    inked = float(np.mean(rgb.min(axis=1) < 0.9))  # pixels darker than the background
    colours = len(np.unique((rgb * 255).astype(np.uint8), axis=0))
    assert 0.005 < inked < 0.9 and colours >= 8, f"{path.name}: {inked:.1%} inked, {colours} colours"


def assert_csv_rows(path: Path, min_rows: int, columns: set[str]) -> list[dict[str, str]]:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) >= min_rows and columns <= set(rows[0]), f"{path.name}: {len(rows)} rows, columns {list(rows[0])[:8]}"
    return rows


def assert_mcap_messages(path: Path, min_messages: int) -> None:
    from mcap.reader import make_reader

    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count >= min_messages, f"{path.name}: {summary.statistics.message_count} messages"
