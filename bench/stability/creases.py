"""Creases: concave edges and corners, the floor by a wall behind the camera, and thin walls meeting edge to
edge at a corner."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.stability import scenes as S
from bench.stability.pictures import strip
from bench.stability.runner import (
    METHOD_ORDER,
    Runner,
)
from bench.stability.sections import Section, f4, picture_rows, run_methods, sgn, table


def case_creases(r: Runner, pics: Path | None) -> Section:
    case = S.creases()
    sec = Section(case.name, case.title)
    rows, pic = [], []
    for shot in case.shots:
        _, pos = r.hits(case, r.camera(case, shot))
        near_left = pos[..., 0] < -2.0 + case.radius  # within R of the left wall (behind the camera)
        sc = run_methods(r, case, shot, {"wall-strip": near_left} if shot.name == "wall-behind" else None)
        for m in METHOD_ORDER:
            s = sc.scores[m]
            sec.summary.append({"case": case.name, "shot": shot.name, "method": m, **s})
            strip_s = sc.scores.get(f"{m}/wall-strip")
            rows.append(
                [shot.name, m, f4(s["rmse"]), sgn(s["bias"])]
                + ([f4(strip_s["rmse"]), sgn(strip_s["bias"])] if strip_s else ["", ""])
            )
        pic += picture_rows(sc, f"{shot.name}: ")
        cam = sc.frames["gtao"].camera
        t = {m: r.time(r.job(case, cam, m), repeats=3)["frame"] for m in ("gtao", "rtao")}
        where = f"creases/{shot.name}" + (" (floor by the wall behind)" if shot.name == "wall-behind" else "")
        key = "/wall-strip" if shot.name == "wall-behind" else ""
        sec.mitigations.append(
            {
                "mitigation": "method rtao (instead of gtao)",
                "where": where,
                "method": "gtao -> rtao",
                "rmse_off": sc.scores[f"gtao{key}"]["rmse"],
                "rmse_on": sc.scores[f"rtao{key}"]["rmse"],
                "ms_off": t["gtao"],
                "ms_on": t["rtao"],
            }
        )
    sec.lines += table(["shot", "method", "RMSE", "bias", "RMSE floor by the wall behind", "bias there"], rows)
    if pics:
        strip(pics / "creases.png", pic)
        sec.pictures.append("creases.png")
    return sec


def corner_window(case: S.Case, shot: S.Shot, pos: np.ndarray) -> np.ndarray:
    """The pixels within R / 4 of all three slabs' inner faces at the corner a shot of the joints case looks
    at, where a ray aimed near an edge is the likeliest to cross it (within R the leak is diluted: ssrt's bias
    there +0.008 notched against +0.005 joined at 256²)."""
    x0 = S.JOINT_CORNERS[shot.name]
    near = case.radius / 4
    return (pos[..., 0] < x0 - 1.0 + near) & (pos[..., 1] < near) & (pos[..., 2] < -1.0 + near)


def case_joints(r: Runner, pics: Path | None) -> Section:
    case = S.joints()
    sec = Section(case.name, case.title)
    rows, pic, corner = [], [], {}
    for shot in case.shots:
        _, pos = r.hits(case, r.camera(case, shot))
        sc = run_methods(r, case, shot, {"corner": corner_window(case, shot, pos)})
        for m in METHOD_ORDER:
            s, c = sc.scores[m], sc.scores[f"{m}/corner"]
            sec.summary.append({"case": case.name, "shot": shot.name, "method": m, **s})
            rows.append([shot.name, m, f4(s["rmse"]), sgn(s["bias"]), f4(c["rmse"]), sgn(c["bias"])])
            corner[(shot.name, m)] = c["rmse"]
        pic += picture_rows(sc, f"{shot.name}: ")
    sec.lines += table(["shot", "method", "RMSE", "bias", "RMSE within R / 4 of all three walls", "bias there"], rows)
    sec.mitigations.append(
        {
            "mitigation": "walls joined (overlapping) instead of edge to edge",
            "where": "joints (within R / 4 of all three walls)",
            "method": "ssrt",
            "rmse_off": corner[("notched", "ssrt")],
            "rmse_on": corner[("joined", "ssrt")],
            "ms_off": None,
            "ms_on": None,
        }
    )
    if pics:
        strip(pics / "joints.png", pic)
        sec.pictures.append("joints.png")
    return sec
