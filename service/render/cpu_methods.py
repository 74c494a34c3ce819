"""AO methods computed on the CPU from the packed G-buffer (registered into a worker's Pipeline).

Filled in by the ray-traced methods (rtao, reference); kept separate so the GL pipeline stays GL only.
"""

from __future__ import annotations

from typing import Any


def register_cpu_methods(pipeline: Any) -> None:
    return None
