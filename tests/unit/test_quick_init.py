"""firmware.laws.frozen.quick_init: the same records as the dataclass's own __init__ builds."""

from __future__ import annotations

import dataclasses
import inspect
from dataclasses import dataclass, field

import pytest

from firmware.control.tick import GroundCommands, TickInputs, TickOutputs
from firmware.laws.frozen import quick_init
from firmware.laws.geometry import Pose
from firmware.wire.neighbour_state import RobotState, decode, encode


def _plain_and_quick() -> tuple[type, type]:
    def make() -> type:
        @dataclass(frozen=True)
        class Rec:
            a: int
            b: float = 2.5
            c: list[int] = field(default_factory=list)
            d: str | None = None

        return Rec

    return make(), quick_init(make())


@pytest.mark.parametrize(
    ("args", "kwargs"),
    [((1,), {}), ((1, 3.0), {}), ((1, 3.0, [4]), {"d": "x"}), ((), {"a": 7, "d": "y"}), ((1,), {"c": [1, 2]})],
)
def test_the_same_fields_defaults_and_keywords_as_the_dataclass(args: tuple, kwargs: dict) -> None:
    plain, quick = _plain_and_quick()
    p, q = plain(*args, **kwargs), quick(*args, **kwargs)
    assert dataclasses.asdict(p) == dataclasses.asdict(q)
    assert repr(p).replace("make.<locals>.", "") == repr(q).replace("make.<locals>.", "")


def test_a_default_factory_runs_per_instance_and_the_record_stays_frozen() -> None:
    _, quick = _plain_and_quick()
    x, y = quick(1), quick(1)
    assert x.c == [] and x.c is not y.c
    assert x == y and x != quick(2)
    with pytest.raises(dataclasses.FrozenInstanceError):
        x.a = 3  # type: ignore[misc]
    assert dataclasses.replace(x, b=9.0) == quick(1, 9.0)
    assert str(inspect.signature(quick)) == str(inspect.signature(_plain_and_quick()[0]))


def test_the_same_errors_for_bad_calls() -> None:
    plain, quick = _plain_and_quick()
    for bad in [lambda c: c(), lambda c: c(1, 2, [], None, 5), lambda c: c(1, e=3), lambda c: c(1, a=2)]:
        with pytest.raises(TypeError):
            bad(plain)
        with pytest.raises(TypeError):
            bad(quick)


def test_only_frozen_dataclasses_without_post_init_or_keyword_only_fields() -> None:
    @dataclass
    class Mutable:
        a: int

    @dataclass(frozen=True)
    class Post:
        a: int

        def __post_init__(self) -> None:
            pass

    @dataclass(frozen=True, kw_only=True)
    class KwOnly:
        a: int

    for cls in (Mutable, Post, KwOnly, int):
        with pytest.raises(TypeError):
            quick_init(cls)


def test_the_firmware_records_that_use_it() -> None:
    s = RobotState(3, 17, 0.17, Pose(1.0, 2.0, 0.5), 0.4, -0.1, "follower", (1.5, 2.5), (0.1, 0.0))
    assert decode(encode(s)) == s and hash(decode(encode(s))) == hash(s) and s.is_finite()
    assert s.predicted(0.27).stamp_s == 0.27 and s.predicted(0.1) is s
    inputs = TickInputs(1, 0.01, 0.01, (0, 0), None, None, {})
    assert inputs.ground == GroundCommands() and inputs.fault is None
    out = TickOutputs((1, 2), s, s.pose, (0.0, 0.0), None)
    assert out.events == () and out.newly_stale == ()
