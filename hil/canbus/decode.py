"""A CAN frame of a robot's bus, decoded for the recording: the CANopen service, and for the PDOs
their mapped CiA 402 objects by name, read from the drives' own EDS (robot_sim/eds, the one place
the object dictionary is written down) rather than from a second copy of the layout here."""

from __future__ import annotations

import functools
import json
from importlib import resources
from typing import Any

import canopen
from canopen.profiles.p402 import State402

from hil.canbus.monitor import service

# The PDOs' communication/mapping parameter pairs: (COB-ID base, mapping index) of the EDS.
_PDOS = {0x180: ("TPDO1", 0x1A00), 0x280: ("TPDO2", 0x1A01), 0x200: ("RPDO1", 0x1600)}
_NMT_STATES = {0: "BOOTUP", 4: "STOPPED", 5: "OPERATIONAL", 127: "PRE-OPERATIONAL"}

# Distinct frames kept decoded (about 600 bytes each). Most of a bus repeats (SYNC, heartbeats, a
# wheel's RPDO at constant speed) and stays cached at this size: 79 % of a square's frames are
# hits, 87 % at 50 000 — which held 30 MiB, the TPDOs' position counts making most of them
# distinct. Least recently used first out, one at a time: the cache's memory stays where it filled
# to and the recurring frames stay hits (emptied whenever it filled, it was suspected of the
# recorder's RSS steps in an hour's soak; it was not one: docs/benchmarks.md, the hour at f3027f8).
SEEN_MAX = 4096


def _eds() -> str:
    return str(resources.files("robot_sim") / "eds" / "cf-wheel-drive.eds")


class FrameDecoder:
    """Decodes frames of drives with these node ids (the same EDS for each)."""

    def __init__(self, node_ids: tuple[int, ...]) -> None:
        od = canopen.objectdictionary.import_od(_eds(), node_ids[0])
        self._layout: dict[int, tuple[str, list[tuple[str, canopen.objectdictionary.ODVariable, int]]]] = {}
        for base, (name, mapping) in _PDOS.items():
            fields: list[tuple[str, canopen.objectdictionary.ODVariable, int]] = []
            offset = 0
            record = od[mapping]
            if isinstance(record, canopen.objectdictionary.ODVariable):
                raise ValueError(f"EDS: 0x{mapping:04X} is not a PDO mapping record")
            for sub in list(record.values())[1:]:
                index, subindex, bits = sub.default >> 16, (sub.default >> 8) & 0xFF, sub.default & 0xFF
                entry = od[index]
                var = entry if isinstance(entry, canopen.objectdictionary.ODVariable) else entry[subindex]
                fields.append((_snake(var.name), var, offset))
                offset += bits // 8
            for node in node_ids:
                self._layout[base + node] = (name, fields)
        # functools' C cache, per decoder: a frame's key is (arb_id, data), data as bytes.
        self._record = functools.lru_cache(maxsize=SEEN_MAX)(self._record_uncached)

    @property
    def cache(self) -> functools._CacheInfo:
        """The frame cache's hits, misses and size."""
        return self._record.cache_info()

    def decode(self, arb_id: int, data: bytes) -> dict[str, Any]:
        """{service, node, and the decoded fields}; a frame that does not parse keeps its service only."""
        return self.record(arb_id, data)[0]

    def record(self, arb_id: int, data: bytes) -> tuple[dict[str, Any], bytes]:
        """(the decoded fields, the recording's JSON message {id, data (hex), ...the fields}).
        Cyclic traffic repeats itself (a wheel at constant speed): each distinct frame is decoded
        and encoded once, which is most of what recording a bus costs."""
        return self._record(arb_id, data)

    def _record_uncached(self, arb_id: int, data: bytes) -> tuple[dict[str, Any], bytes]:
        dec = self._decode(arb_id, data)
        return dec, json.dumps({"id": arb_id, "data": data.hex(), **dec}).encode()

    def _decode(self, arb_id: int, data: bytes) -> dict[str, Any]:
        out: dict[str, Any] = {"service": service(arb_id)}
        if arb_id not in (0x000, 0x080):
            out["node"] = arb_id & 0x7F
        pdo = self._layout.get(arb_id)
        try:
            if pdo is not None:
                for name, var, offset in pdo[1]:
                    size = len(var) // 8
                    out[name] = var.decode_raw(bytes(data[offset : offset + size]))
                if "statusword" in out:
                    out["state402"] = next((s for s, (m, v) in State402.SW_MASK.items() if out["statusword"] & m == v), "?")
            elif out["service"] == "EMCY" and len(data) >= 3:
                out["error_code"] = f"0x{int.from_bytes(data[0:2], 'little'):04X}"
                out["error_register"] = data[2]
            elif out["service"] == "heartbeat" and data:
                out["nmt_state"] = _NMT_STATES.get(data[0] & 0x7F, str(data[0]))
        except (ValueError, IndexError, TypeError, canopen.ObjectDictionaryError):
            out["undecodable"] = True  # a short or odd frame: the bytes are in the message anyway
        return out


def _snake(name: str) -> str:
    return "_".join(name.lower().replace("-", " ").split())
