"""Field types the request models share: finite numbers, 3-vectors, 3x3 and 4x4 matrices (row-major)."""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import AfterValidator, BeforeValidator, Field


def _finite(v: float) -> float:
    if not math.isfinite(v):
        raise ValueError("must be a finite number")
    return v


def _three(v: Any) -> Any:
    # One message for a vector of the wrong length (pydantic reports a missing or extra item by index).
    if isinstance(v, list | tuple) and len(v) != 3:
        raise ValueError(f"must be 3 numbers [x, y, z], got {len(v)}")
    return v


def _direction(v: tuple[float, float, float]) -> tuple[float, float, float]:
    """The unit vector along ``v``, scaled by its largest part first, so that [1e308, 1e308, 0] is one too."""
    big = max(abs(c) for c in v)
    if big == 0:
        raise ValueError(f"must be a non-zero direction [x, y, z], got {list(v)}")
    x, y, z = (c / big for c in v)
    length = math.hypot(x, y, z)
    return (x / length, y / length, z / length)


Finite = Annotated[float, AfterValidator(_finite)]
Vec3 = Annotated[tuple[Finite, Finite, Finite], BeforeValidator(_three)]
Direction = Annotated[Vec3, AfterValidator(_direction)]  # a non-zero Vec3, made unit
Matrix4 = Annotated[list[Annotated[list[Finite], Field(min_length=4, max_length=4)]], Field(min_length=4, max_length=4)]
Matrix3 = Annotated[list[Annotated[list[Finite], Field(min_length=3, max_length=3)]], Field(min_length=3, max_length=3)]
