"""Finds the GLSL files, installed as the package ``service.shaders`` or beside the source tree."""

from __future__ import annotations

import importlib.resources
from functools import cache
from importlib.resources.abc import Traversable
from pathlib import Path


@cache
def shader_dir() -> Path | Traversable:
    # A checkout (editable install, or tests run from the repo) has shaders/ at the top of the tree;
    # a wheel carries it as the package service.shaders.
    repo = Path(__file__).resolve().parents[2] / "shaders"
    if (repo / "packing.glsl").is_file():
        return repo
    return importlib.resources.files("service.shaders")  # type: ignore[return-value]


def read_shader(name: str) -> str:
    # joinpath, not "/": an installed namespace package is a MultiplexedPath, not a pathlib.Path.
    return shader_dir().joinpath(name).read_text(encoding="utf-8")


INCLUDES = ("packing.glsl",)
