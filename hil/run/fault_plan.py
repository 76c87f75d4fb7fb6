"""A scenario's planned faults, planned for the HIL run before it starts: the ones robot_sim plays
(in its spec's terms), and the link partitions that take whole hosts off the radio (which need
--hosts and the wall clock). A plan this run cannot play is a BusError naming the field."""

from __future__ import annotations

from typing import Any

from hil.canbus.buses import BusError
from hil.scenario.build import LEFT_NODE, RIGHT_NODE
from hil.scenario.schema import DRIVE_FAULT_EMCY, Scenario


def link_partitions(sc: Scenario, clock: str, hosts: int) -> list[tuple[int, Any]]:
    """(index, partition) of the link-mode partitions, or BusError if this run cannot play them."""
    out = [(k, p) for k, p in enumerate(sc.network.partitions) if p.mode == "link"]
    if out and not hosts:
        raise BusError(
            f"network.partitions[{out[0][0]}].mode = 'link' takes a host's radio link down: it needs fleet run --hosts N"
        )
    if out and clock == "lockstep":
        raise BusError(f"network.partitions[{out[0][0]}].mode = 'link' needs --clock realtime: a link really down is "
                       "noticed on the wall clock (zenoh's 1 s lease), which lockstep makes elastic")  # fmt: skip
    return out


def plan_links(parts: list[tuple[int, Any]], groups: list[tuple[int, ...]], ids: list[int]) -> list[tuple[Any, list[int]]]:
    """Which hosts each link-mode partition takes off the radio. Pulling a host's cable cuts it
    off from all the others, so every group but one must be exactly whole hosts' robots, one host
    each; the one group spanning several hosts (or the robots in no group) keeps its links."""
    plan = []
    for k, p in parts:
        listed = set().union(*p.groups)
        rest = frozenset(set(ids) - listed)
        sides = [g for g in (*p.groups, rest) if g]
        host_sets = []
        for g in sides:
            hs = {h for h, members in enumerate(groups) if set(members) & g}
            split = [h for h in hs if not set(groups[h]) <= g]
            if split:
                raise BusError(
                    f"network.partitions[{k}].groups: host {split[0]} (robots {list(groups[split[0]])}) would be split; "
                    f"a link partition cuts whole hosts off (--hosts places robots as {[list(g) for g in groups]})"
                )
            host_sets.append(sorted(hs))
        multi = [hs for hs in host_sets if len(hs) > 1]
        if len(multi) > 1:
            raise BusError(f"network.partitions[{k}].groups: only one side may span several hosts (one cable per host)")
        keep = multi[0] if multi else host_sets[0]
        plan.append((p, sorted(h for hs in host_sets if hs is not keep for h in hs)))
    return plan


def sim_faults(sc: Scenario) -> list[tuple[int, int, int, str, int, float]]:
    """The planned faults robot_sim plays, in its spec's terms (robot_sim.server.SimOptions.faults)."""
    node = {"left": LEFT_NODE, "right": RIGHT_NODE}
    out = []
    for f in sc.faults:
        if f.kind in ("drive_fault", "sensor_dropout", "can_loss"):
            start = f.tick(sc.dt_s)
            value = f.ratio if f.kind == "can_loss" else DRIVE_FAULT_EMCY
            out.append((f.robot, start, start + round(f.duration_s / sc.dt_s), f.kind, node[f.drive], value))
    return out
