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

# How much of the view the AO radius may span (service/scene/views.py: radius_reach, R over the view's height
# at the mesh's depth) for the chart to speak for a screen-space method: the chart's 54 views span 0.04-0.52.
# Past that the one-layer methods miss more of R's occluders the wider it gets (off the image, behind their
# one depth layer) and their error grows fast, while the ray tracer's does not; the choice is then among the
# ray-traced entries. Measured at 128² on 8 bench views with their radius scaled 1-10x, PSNR against a
# 128-ray truth (hemisphere/high, gtao, ssrt at their defaults, rtao with 4 rays): at the views' own radii
# (reach 0.09-0.30) hemisphere 18.4-31.0 dB, rtao 30.2-39.6; at reach 0.51-0.63 hemisphere 9.1-18.7, gtao
# 12.4-26.0, ssrt 21.6-34.3, rtao 28.4-37.3; at 0.83-1.57 hemisphere 2.4-15.9, rtao 27.7-37.7.
SCREEN_REACH = 0.55
RAY_TRACED = ("rtao",)  # the methods whose error does not grow with the reach: they trace the mesh itself


def reach_note(reach: float) -> str:
    """What a request is told when its radius spans more of the view than the chart measured."""
    return (
        f"the radius spans {reach:.2f} of the view's height at the mesh, past the {SCREEN_REACH:g} the chart's "
        "views reach: screen-space methods miss most of its occluders (AO too open), rtao traces them"
    )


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


def _ray_traced(entries: list[dict[str, Any]], reach: float) -> tuple[list[dict[str, Any]], str]:
    """The entries to choose from at this reach (beyond SCREEN_REACH: the ray-traced ones) and what to add to
    the note."""
    traced = [e for e in entries if e["method"] in RAY_TRACED]
    if reach <= SCREEN_REACH or not traced:
        return entries, ""
    return traced, f"; {reach_note(reach)}: chosen among the ray-traced entries"


def choose(
    target_psnr: float | None,
    renderer: str | None,
    blur: bool = True,
    resolutions: tuple[str, ...] = ("full",),
    reach: float = 0.0,
) -> Choice:
    """The cheapest entry meeting ``target_psnr``; ``reach``: the view's radius_reach (past SCREEN_REACH only
    the ray-traced entries)."""
    used, fallback, cls, entries = _entries(renderer, blur, resolutions)
    entries, why_traced = _ray_traced(entries, reach)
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
        f"({cls['renderer']}){fallback}{why_traced}"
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
# went back and forth with it; with a band of 0.05 it flipped again (2026-12-24) when rtao/ultra@half, at
# 1.58x in one run, came in at 1.39x in the next, an hour later on the same code: the ratios move by about
# 10% between runs here, so the band is as wide.
DEFAULT_COST_BAND = 0.10


def _within_budget(e: dict[str, Any], budget: float) -> bool:
    return e["ms"] <= budget * (1 + DEFAULT_COST_BAND if e.get("incumbent") else 1 - DEFAULT_COST_BAND)


def default_choice(
    renderer: str | None, blur: bool = True, resolutions: tuple[str, ...] = ("full",), reach: float = 0.0
) -> Choice:
    """The most accurate entry within the budget; ``reach``: the view's radius_reach (past SCREEN_REACH the
    most accurate ray-traced entry within the budget, else the cheapest: accuracy there is worth the time)."""
    used, fallback, cls, entries = _entries(renderer, blur, resolutions)
    _, _, _, full = _entries(renderer, blur)
    size = chart_size()
    base = next(e for e in full if (e["method"], e["preset"]) == DEFAULT_BASELINE)
    budget = DEFAULT_COST_FACTOR * base["ms"]
    entries = [e for e in entries if e["method"] not in ("reference",)]
    entries, why_traced = _ray_traced(entries, reach)
    affordable = [e for e in entries if _within_budget(e, budget)]
    within = f"at about {DEFAULT_COST_FACTOR:g}x the time of {'/'.join(DEFAULT_BASELINE)}"
    if affordable:
        e = max(affordable, key=lambda e: (e["psnr"], -e["ms"]))
        why = f"the most accurate the measured chart offers {within}"
    else:  # only past the reach: no ray-traced entry within the budget at these resolutions
        e = min(entries, key=lambda e: (e["ms"], -e["psnr"]))
        why = f"the cheapest ray-traced entry of the measured chart (none comes {within})"
    note = (
        f"default (no method given): {_label(e)}): {why}; "
        f"held-out PSNR {e['psnr']:.1f} dB (hemisphere {base['psnr']:.1f} dB), "
        f"{e['ms']:.0f} ms per {_frame(size)} (hemisphere {base['ms']:.0f} ms) on {used} GL "
        f"({cls['renderer']}){fallback}{why_traced}"
    )
    return Choice(e["method"], e["preset"], int(e["samples"]), float(e["psnr"]), float(e["ms"]), used, note, _scale(e))
