"""A leader that drives a fixed (v, omega): the paper's Experiments 1-3."""

from __future__ import annotations

from dataclasses import dataclass

from firmware.control.controllers._base import Command, Law, LawInput
from firmware.control.params import bounded
from firmware.control.registry import register


@dataclass(frozen=True)
class ConstantGains:
    speed_mps: float = bounded(1.0, -100.0, 100.0, "m/s", "leader speed")
    omega_rps: float = bounded(0.0, -10.0, 10.0, "rad/s", "leader turn rate")


@register("constant", role="leader", gains=ConstantGains)
class ConstantLeader(Law):
    """Leader: constant speed and turn rate."""

    def step(self, x: LawInput) -> Command:
        g: ConstantGains = self.cfg.gains
        return Command(g.speed_mps, g.omega_rps)
