"""``method: "auto"``: the cheapest method and preset whose measured HELD-OUT PSNR meets a target; and what a
request that names no method gets (:func:`default_choice`): the most accurate at about the old default's cost.

The measurements are ``method_table.json`` beside this file, written by ``python -m bench.accuracy``: per
hardware class (software GL such as llvmpipe, or a GPU), each method/preset/blur with its time per frame
(at the table's "size") and its PSNR against the ray-traced reference over the held-out scenes. The class in use is read
from the GL renderer string; when the table has no entry for it, the software table is used and the note
says so. Knows no GL and no HTTP: planning calls it with the renderer name it has.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any

SOFTWARE = "software"
GPU = "gpu"
SOFTWARE_RENDERERS = ("llvmpipe", "softpipe", "swrast", "swiftshader", "lavapipe", "software")
# Without a target, auto aims at this held-out PSNR (dB): about the accuracy of the best screen-space
# presets on the software table, see docs/accuracy.md.
DEFAULT_TARGET_PSNR = 24.0


UNKNOWN = "unknown"


def hardware_class(renderer: str | None) -> str:
    """'software' for a CPU rasteriser (llvmpipe, softpipe, ...), 'gpu' for anything else that names
    itself, 'unknown' without a name (no worker has reported yet)."""
    name = (renderer or "").strip().lower()
    if not name or name == UNKNOWN:
        return UNKNOWN
    return SOFTWARE if any(s in name for s in SOFTWARE_RENDERERS) else GPU


@cache
def load_table() -> dict[str, Any]:
    text = resources.files("service.render").joinpath("method_table.json").read_text(encoding="utf-8")
    return json.loads(text)


@dataclass(frozen=True)
class Choice:
    method: str
    preset: str
    samples: int
    psnr: float
    ms: float
    hardware: str
    note: str
    ao_scale: float = 1.0  # 0.5: the entry was measured at half-resolution AO (ao_resolution "half")


def _entries(
    renderer: str | None, blur: bool, resolutions: tuple[str, ...] = ("full",)
) -> tuple[str, str, dict[str, Any], list[dict[str, Any]]]:
    """(class used, fallback note, the class's table, its entries with this blur setting at these AO
    resolutions)."""
    table = load_table()
    classes = table["classes"]
    wanted = hardware_class(renderer)
    used = wanted if wanted in classes else SOFTWARE
    fallback = ""
    if used != wanted:
        fallback = (
            " (GL renderer unknown: used the software table)"
            if wanted == UNKNOWN
            else f" (no {wanted} measurements in the table: used the {used} one)"
        )
    entries = [e for e in classes[used]["entries"] if bool(e["blur"]) == blur]
    at = [e for e in entries if e.get("resolution", "full") in resolutions]
    # A table measured without those resolutions: choose among its full-resolution entries.
    return used, fallback, classes[used], at or [e for e in entries if e.get("resolution", "full") == "full"]


def _scale(e: dict[str, Any]) -> float:
    return 0.5 if e.get("resolution") == "half" else 1.0


def _label(e: dict[str, Any]) -> str:
    half = " at half resolution" if e.get("resolution") == "half" else ""
    return f"{e['method']}/{e['preset']} ({e['samples']} samples{half}"


def chart_size() -> int:
    """The image side the chart was measured at."""
    return int(load_table().get("size", 512))


def _frame(size: int) -> str:
    return f"{size}x{size} frame"


def choose(
    target_psnr: float | None, renderer: str | None, blur: bool = True, resolutions: tuple[str, ...] = ("full",)
) -> Choice:
    used, fallback, cls, entries = _entries(renderer, blur, resolutions)
    size = chart_size()
    target = DEFAULT_TARGET_PSNR if target_psnr is None else float(target_psnr)
    meeting = [e for e in entries if e["psnr"] >= target]
    if meeting:
        e = min(meeting, key=lambda e: (e["ms"], -e["psnr"]))
        why = f"cheapest with held-out PSNR >= {target:g} dB"
    else:
        e = max(entries, key=lambda e: (e["psnr"], -e["ms"]))
        why = f"nothing reaches {target:g} dB: the most accurate measured"
    note = (
        f"auto: {_label(e)}, blur {'on' if blur else 'off'}): {why}; "
        f"held-out PSNR {e['psnr']:.1f} dB, {e['ms']:.0f} ms per {_frame(size)} on {used} GL "
        f"({cls['renderer']}){fallback}"
    )
    return Choice(e["method"], e["preset"], int(e["samples"]), float(e["psnr"]), float(e["ms"]), used, note, _scale(e))


# What a request that names no method gets: the most accurate method/preset of the measured chart that
# costs at most this many times the old default (hemisphere at its default preset), on the hardware class
# in use. The old default is the yardstick because a user who names no method expects its cost.
DEFAULT_BASELINE = ("hemisphere", "medium")
DEFAULT_COST_FACTOR = 1.5
# A band about that bound, so that the default does not flip with the machine's noise between two runs of
# the chart: an entry the last chart chose (marked "incumbent" in the table by bench.accuracy) keeps its place
# up to (1 + band) x the budget, any other must come in under (1 - band) x. rtao/high@half measured 1.42x,
# 1.59x and 1.31-1.38x of the old default in runs a few days apart on this 2-core host, and the default
# went back and forth with it.
DEFAULT_COST_BAND = 0.05


def _within_budget(e: dict[str, Any], budget: float) -> bool:
    return e["ms"] <= budget * (1 + DEFAULT_COST_BAND if e.get("incumbent") else 1 - DEFAULT_COST_BAND)


def default_choice(renderer: str | None, blur: bool = True, resolutions: tuple[str, ...] = ("full",)) -> Choice:
    used, fallback, cls, entries = _entries(renderer, blur, resolutions)
    _, _, _, full = _entries(renderer, blur)
    size = chart_size()
    base = next(e for e in full if (e["method"], e["preset"]) == DEFAULT_BASELINE)
    budget = DEFAULT_COST_FACTOR * base["ms"]
    affordable = [e for e in entries if _within_budget(e, budget) and e["method"] not in ("reference",)]
    e = max(affordable, key=lambda e: (e["psnr"], -e["ms"]))
    note = (
        f"default (no method given): {_label(e)}): the most accurate "
        f"the measured chart offers at about {DEFAULT_COST_FACTOR:g}x the time of "
        f"{'/'.join(DEFAULT_BASELINE)}; held-out PSNR {e['psnr']:.1f} dB (hemisphere {base['psnr']:.1f} dB), "
        f"{e['ms']:.0f} ms per {_frame(size)} (hemisphere {base['ms']:.0f} ms) on {used} GL "
        f"({cls['renderer']}){fallback}"
    )
    return Choice(e["method"], e["preset"], int(e["samples"]), float(e["psnr"]), float(e["ms"]), used, note, _scale(e))
