"""`ssao-service serve` (the HTTP service) and `ssao-service openapi` (export the OpenAPI document)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any


def add_parsers(sub: Any) -> None:
    s = sub.add_parser(
        "serve",
        help="run the HTTP service (settings from SSAO_* variables)",
        description="Run the HTTP service; flags override the SSAO_HOST, SSAO_PORT and SSAO_WORKERS settings.",
    )
    s.add_argument("--host", metavar="ADDR", help="address to listen on (default: SSAO_HOST or 127.0.0.1)")
    s.add_argument("--port", type=int, metavar="N", help="port (default: SSAO_PORT or 8000)")
    s.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="render worker processes (default: SSAO_WORKERS or the usable cores, at most 8)",
    )
    s.set_defaults(func=serve)

    o = sub.add_parser("openapi", help="export the OpenAPI document", description="Write the OpenAPI document.")
    o.add_argument("--output", default="openapi/openapi.json", metavar="FILE", help="(default: openapi/openapi.json)")
    o.set_defaults(func=openapi)


def serve(args: argparse.Namespace) -> int:
    import uvicorn

    for key in ("host", "port", "workers"):
        value = getattr(args, key)
        if value is not None:
            os.environ[f"SSAO_{key.upper()}"] = str(value)
    from service.api.logs import logging_config
    from service.settings import Settings

    s = Settings()
    uvicorn.run(
        "service.api.app:create_app",
        factory=True,
        host=s.host,
        port=s.port,
        log_level=s.log_level,
        log_config=logging_config(s.log_level, s.log_json),
        access_log=False,  # service.api.middleware logs every request, with its request id
        timeout_graceful_shutdown=30,
    )
    return 0


def openapi(args: argparse.Namespace) -> int:
    from service.api.openapi import export

    path = export(Path(args.output))
    print(f"wrote {path}", file=sys.stderr)
    return 0
