"""Multipart forms read strictly: a body that stops before its closing boundary is a 400, never a render of
whatever arrived, and only the fields a route names are accepted.

Why a parser of our own: python-multipart calls ``on_end`` only when it reaches the closing boundary
(``--BOUNDARY--``), but its ``MultipartParser.finalize()`` does not check that it did (a TODO in its source),
and Starlette's ``MultiPartParser`` keeps every part that ended before the cut. A body cut inside the mesh part
therefore parsed as a form without a mesh, and the request rendered the built-in sample (HTTP 200). Routes
that take a form use ``FormRoute``, whose requests parse multipart bodies with ``CompleteMultiPartParser``;
``form_fields`` (a dependency) then checks the field names and kinds.
"""

from __future__ import annotations

import difflib
from collections.abc import Awaitable, Callable, Sequence
from contextlib import aclosing

from fastapi import Request, Response
from fastapi.routing import APIRoute
from python_multipart.multipart import parse_options_header
from starlette.datastructures import FormData, UploadFile
from starlette.exceptions import HTTPException
from starlette.formparsers import MultiPartException, MultiPartParser

from service.request.errors import RequestError

INCOMPLETE = (
    "the multipart body ended before its closing boundary (--{boundary}--): the upload was cut short or is "
    "malformed, so nothing was rendered; send the whole body again"
)


class MalformedForm(HTTPException):
    """A 400 for a body that is not a whole multipart form (FastAPI re-raises HTTPExceptions from the body
    parse; any other exception there would become its generic "There was an error parsing the body")."""

    type = "malformed_multipart"

    def __init__(self, detail: str) -> None:
        super().__init__(status_code=400, detail=detail)


class MalformedJson(MalformedForm):
    type = "json_invalid"


class CompleteMultiPartParser(MultiPartParser):
    """Starlette's parser, plus the check python-multipart leaves out: the closing boundary was reached."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.complete = False

    def on_end(self) -> None:
        self.complete = True

    async def parse(self) -> FormData:
        form = await super().parse()
        if not self.complete:
            await form.close()
            _, options = parse_options_header(self.headers["Content-Type"])
            boundary = options.get(b"boundary", b"").decode("latin-1")[:70]
            raise MultiPartException(INCOMPLETE.format(boundary=boundary))
        return form


# A JSON body stands for the form's `params` text field alone (what a script that names a sample or a
# mesh_id sends: no file to carry, no form to build); routes without that field answer 415.
JSON_FIELD = "params"


def is_json(content_type: str | bytes | None) -> bool:
    value = content_type.decode("latin-1") if isinstance(content_type, bytes) else (content_type or "")
    media = value.split(";")[0].strip().lower()
    return media == "application/json" or (media.startswith("application/") and media.endswith("+json"))


class FormRequest(Request):
    """A request whose multipart body is parsed by ``CompleteMultiPartParser``, and whose JSON body reads as a
    form of one `params` text field (other bodies as Starlette does)."""

    async def _get_form(
        self,
        *,
        max_files: int | float = 1000,
        max_fields: int | float = 1000,
        max_part_size: int = 1024 * 1024,
    ) -> FormData:
        if self._form is None:
            content_type, _ = parse_options_header(self.headers.get("Content-Type"))
            if is_json(content_type):
                raw = await self.body()
                try:
                    text = raw.decode("utf-8-sig")
                except UnicodeDecodeError as exc:
                    raise MalformedJson(
                        f"the JSON body is not UTF-8: byte {exc.start} ({raw[exc.start]:#04x})"
                    ) from None
                self._form = FormData([(JSON_FIELD, text)] if text.strip() else [])
            elif content_type == b"multipart/form-data":
                try:
                    async with aclosing(self.stream()) as stream:
                        parser = CompleteMultiPartParser(
                            self.headers,
                            stream,
                            max_files=max_files,
                            max_fields=max_fields,
                            max_part_size=max_part_size,
                        )
                        self._form = await parser.parse()
                except MultiPartException as exc:
                    raise MalformedForm(exc.message) from None
        return await super()._get_form(max_files=max_files, max_fields=max_fields, max_part_size=max_part_size)


class FormRoute(APIRoute):
    """The route class of every router whose routes take a form (``APIRouter(route_class=FormRoute)``)."""

    def get_route_handler(self) -> Callable[[Request], Awaitable[Response]]:
        handler = super().get_route_handler()

        async def strict_form_handler(request: Request) -> Response:
            return await handler(FormRequest(request.scope, request.receive))

        return strict_form_handler


def _accepted(files: Sequence[str], texts: Sequence[str]) -> str:
    named = [f"`{f}` (a file: curl -F {f}=@PATH)" for f in files] + [f"`{t}` (a text field)" for t in texts]
    return ", ".join(named[:-1]) + (" and " if len(named) > 1 else "") + named[-1]


def form_fields(files: Sequence[str] = (), texts: Sequence[str] = ()) -> Callable[[Request], Awaitable[None]]:
    """A dependency: the request is a form (415 otherwise) that holds only the named file and text fields, each
    at most once and of its kind (422 naming the field received and the ones expected)."""
    allowed = (*files, *texts)
    takes_json = JSON_FIELD in texts
    accepted = _accepted(files, texts) + (
        f", or an application/json body: the `{JSON_FIELD}` object" if takes_json else ""
    )

    async def check_form(request: Request) -> None:
        content_type = request.headers.get("content-type", "")
        form_type = content_type.startswith(("multipart/form-data", "application/x-www-form-urlencoded"))
        if content_type and not form_type and not (takes_json and is_json(content_type)):
            raise RequestError(
                415,
                ["header", "Content-Type"],
                f"{content_type.split(';')[0]} is not accepted: send multipart/form-data with {accepted}",
                "unsupported_media_type",
            )
        if not isinstance(request, FormRequest):  # a programming error: the router lacks route_class=FormRoute
            raise RuntimeError(f"{request.url.path}: form routes must use route_class=FormRoute")
        form = await request.form()
        seen: set[str] = set()
        for name, value in form.multi_items():
            if name not in allowed:
                close = difflib.get_close_matches(name, allowed, n=1, cutoff=0.6)
                hint = f"did you mean `{close[0]}`? " if close else ""
                raise RequestError(
                    422,
                    ["body", name],
                    f"unknown form field `{name}`: {hint}this route takes {accepted}",
                    "unknown_field",
                )
            if name in seen:
                raise RequestError(422, ["body", name], f"`{name}` was sent more than once: send it once", "repeated")
            seen.add(name)
            is_file = isinstance(value, UploadFile)
            if name in files and not is_file:
                raise RequestError(
                    422,
                    ["body", name],
                    f"`{name}` must be a file part (curl -F {name}=@PATH; -F {name}=PATH sends the path as text)",
                    "file_expected",
                )
            if name in texts and is_file:
                raise RequestError(
                    422,
                    ["body", name],
                    f"`{name}` must be a text field, not a file (curl -F '{name}=...' or -F {name}=<FILE reads "
                    "the file into a text field)",
                    "text_expected",
                )

    return check_form
