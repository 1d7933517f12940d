"""Length units of packets and presets (``../shared/spec/photo-packet.md``: mm | cm | m)."""
from __future__ import annotations

UNITS = {"mm": 1.0, "cm": 10.0, "m": 1000.0}  # in millimetres


def factor(src: str, dst: str) -> float:
    """How many ``dst`` units one ``src`` unit is (factor("cm", "mm") == 10)."""
    return UNITS[src] / UNITS[dst]
