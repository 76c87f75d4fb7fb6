"""The law registry: every control law the scenario's ``controller`` field can name.

A law is one module in ``firmware/control/controllers/`` that declares its gains (with bounds)
and registers its class here with what it needs (a leader to follow, in-neighbours, a route) and
how a run judges it (its reference: a follow point behind a leader, or a place in the formation).
The scenario schema, the tick, the ground station's parameters and the metrics all read this
table, so adding a law touches nothing else.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

FOLLOW_POINT = "follow_point"  # the follower's place: leader pose + follow_offset (leader's frame)
FORMATION = "formation"  # the follower's place: leader position - h_leader + h_i (world frame)

NEEDS_LEADER = "leader"  # a `leader` id to follow
NEEDS_IN_NEIGHBOUR = "in_neighbour"  # at least one in-neighbour on the digraph
NEEDS_ROUTE = "route"  # a goal or waypoints


@dataclass(frozen=True)
class LawSpec:
    name: str
    role: str  # "leader" | "follower"
    gains: type  # frozen dataclass of bounded fields (firmware.control.params)
    factory: Callable[..., Any]  # (RobotConfig, initial Pose) -> the law's object
    reference: str | None = None  # FOLLOW_POINT | FORMATION | None (a leader has no place)
    needs: frozenset[str] = frozenset()
    # The paper's Table 1 criterion (follower speed settles on the leader's) applies to it.
    speed_settling: bool = False
    doc: str = ""


_LAWS: dict[str, LawSpec] = {}
_loaded = False


def register(
    name: str,
    *,
    role: str,
    gains: type,
    reference: str | None = None,
    needs: frozenset[str] = frozenset(),
    speed_settling: bool = False,
) -> Callable[[type], type]:
    """Class decorator: ``@register("pid", role="follower", gains=PidGains, ...)``."""

    def deco(cls: type) -> type:
        if name in _LAWS and _LAWS[name].factory is not cls:
            raise ValueError(f"law {name!r} registered twice")
        doc = (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else ""
        _LAWS[name] = LawSpec(name, role, gains, cls, reference, frozenset(needs), speed_settling, doc)
        return cls

    return deco


def laws() -> dict[str, LawSpec]:
    """Every registered law, by name (each module of the controllers package, imported once)."""
    global _loaded
    if not _loaded:
        from firmware.control import controllers

        for mod in pkgutil.iter_modules(controllers.__path__):
            if not mod.name.startswith("_"):
                importlib.import_module(f"{controllers.__name__}.{mod.name}")
        _loaded = True
    return _LAWS


def law(name: str) -> LawSpec:
    try:
        return laws()[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r} (known: {', '.join(laws())})") from None
