"""Finds the GLSL files, installed as the package ``service.shaders`` or beside the source tree."""

from __future__ import annotations

import importlib.resources
from functools import cache
from pathlib import Path


@cache
def shader_dir() -> Path:
    # A checkout (editable install, or tests run from the repo) has shaders/ at the top of the tree;
    # a wheel carries it as the package service.shaders.
    repo = Path(__file__).resolve().parents[2] / "shaders"
    if (repo / "packing.glsl").is_file():
        return repo
    return Path(str(importlib.resources.files("service.shaders")))


def read_shader(name: str) -> str:
    return (shader_dir() / name).read_text(encoding="utf-8")


INCLUDES = ("packing.glsl",)
