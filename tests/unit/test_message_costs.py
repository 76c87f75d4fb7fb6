"""hil.perf.message_costs: the cold-tick measurement times the firmware's real decoding paths
(no timing is asserted: the figures are the benchmark's to report)."""

from __future__ import annotations

from hil.perf import message_costs


def test_tick_inputs_decode_on_the_firmware_paths() -> None:
    with message_costs.tick_inputs() as work:
        assert work() is True  # a pose fix, a TPDO's variables and a neighbour state, each decoded
        assert work() is True  # and again: nothing of the first call's is reused


def test_after_sleep_reports_a_figure_per_gap() -> None:
    out = message_costs.after_sleep(gaps_s=(0.0,), n=5)  # unit tests never sleep: no gap here
    assert list(out) == ["0ms"]
    assert out["0ms"] > 0
