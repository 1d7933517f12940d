"""The path-traced reference packets (references/README.md) and their build (``references.build``)."""
from __future__ import annotations

import json
from pathlib import Path

BOARD_PRESET = Path(__file__).resolve().parent.parent / "materials" / "reference-slots" / "board.toml"


def board_binds(packet) -> dict[str, str]:
    """``{slot: materials/reference-slots/board.toml}`` for the packet's board slots (truth.json
    ``kind = "board"``): what the benchmarks bind, so the board is drawn grey; it lies outside
    every mask and is not fitted. Empty for a packet without truth.json."""
    truth = Path(packet) / "truth.json"
    slots = json.loads(truth.read_text()).get("slots", {}) if truth.is_file() else {}
    return {s: str(BOARD_PRESET) for s, t in slots.items() if t.get("kind") == "board"}
