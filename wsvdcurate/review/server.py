"""`wsvdcurate review OUT --serve`: the review page on 127.0.0.1, with a verdict per click.

It serves the page, its files of cards' data (made in memory, as `review` writes them), the
pictures under OUT (JPEG and PNG, nothing else: not the manifests, not
the EXRs) and the overrides. A verdict changes only on a POST that carries the token printed in
the page it served (another page open in the same browser cannot read it, so cannot forge a
click), from a page whose Host is this server (no DNS rebinding).
"""

from __future__ import annotations

import json
import logging
import secrets
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlsplit

from ..out import REVIEW_PAGE, OutStore, open_out
from ..overrides import OverridesError, read_overrides, set_override
from ..tables import Tables
from .page import overrides_json, paged_page_data, render_page, script_json, shots_file_text
from .paging import file_key
from .select import EVERY_SHOT, Selection

log = logging.getLogger("wsvdcurate")
HOST = "127.0.0.1"
PICTURE_TYPES = {".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".png": "image/png"}
MAX_BODY = 64 * 1024
TOKEN_HEADER = "X-WSVD-Token"
PAGE_URL = "/" + REVIEW_PAGE
API_URL = "/api/overrides"
SECURITY_HEADERS = {"X-Content-Type-Options": "nosniff", "Referrer-Policy": "no-referrer",
                    "X-Frame-Options": "DENY", "Cache-Control": "no-store"}


class ReviewServer(ThreadingHTTPServer):
    """The page's data and its files of cards' data are made once; the overrides are read at
    every request."""

    daemon_threads = True

    def __init__(self, out: OutStore | Path, tables: Tables, port: int,
                 selection: Selection = EVERY_SHOT) -> None:
        super().__init__((HOST, port), ReviewHandler)
        self.out = open_out(out)
        self.token = secrets.token_urlsafe(32)
        data = paged_page_data(self.out, tables, selection.shots(tables), selection.describe())
        self.data_json = script_json(data.summary)
        self.files = {"/" + file_key(part["file"]): shots_file_text(part).encode()
                      for part in data.files}
        self.shots: dict[str, set[int]] = {}
        for row in tables.read("shots", ["video_id", "shot"]).to_pylist():
            self.shots.setdefault(row["video_id"], set()).add(row["shot"])
        for video_id in tables.read("videos", ["video_id"]).column(0).to_pylist():
            self.shots.setdefault(video_id, set())

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.server_address[1]}{PAGE_URL}"


def picture_key(out: OutStore, url_path: str) -> str | None:
    """The key of the picture in OUT that a URL path names, or None (outside OUT, `..`, not a
    picture, missing)."""
    parts = unquote(url_path).split("/")
    if any(p in ("..", ".") or "\\" in p or "\x00" in p for p in parts):
        return None
    key = "/".join(p for p in parts if p)
    if Path(key).suffix.lower() not in PICTURE_TYPES or out.key_of(out.location(key)) != key:
        return None  # a link that leads out of OUT resolves to another key, or none
    return key if out.is_file(key) else None


class ReviewHandler(BaseHTTPRequestHandler):
    server: ReviewServer
    protocol_version = "HTTP/1.1"

    def log_message(self, format: str, *args: Any) -> None:
        log.debug("review: " + format, *args)

    def _send(self, status: int, body: bytes, content_type: str,
              extra: dict[str, str] | None = None) -> None:
        self.send_response(status)
        for name, value in {**SECURITY_HEADERS, "Content-Type": content_type,
                            "Content-Length": str(len(body)), **(extra or {})}.items():
            self.send_header(name, value)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, value: Any) -> None:
        self._send(status, json.dumps(value).encode(), "application/json")

    def _not_found(self) -> None:
        self._send(HTTPStatus.NOT_FOUND, b"not found\n", "text/plain; charset=utf-8")

    def do_GET(self) -> None:
        path = urlsplit(self.path).path
        if path == "/":
            self._send(HTTPStatus.FOUND, b"", "text/plain", {"Location": PAGE_URL})
        elif path == PAGE_URL:
            html = render_page(self.server.data_json, overrides_json(self.server.out),
                               self.server.token)
            self._send(HTTPStatus.OK, html.encode(), "text/html; charset=utf-8")
        elif path in self.server.files:
            self._send(HTTPStatus.OK, self.server.files[path], "text/javascript; charset=utf-8")
        elif path == API_URL:
            self._json(HTTPStatus.OK, {"overrides": self._overrides()})
        elif path == "/favicon.ico":  # asked for by every browser; there is none
            self._send(HTTPStatus.NO_CONTENT, b"", "image/x-icon")
        else:
            picture = picture_key(self.server.out, path)
            if picture is None:
                self._not_found()
                return
            self._send(HTTPStatus.OK, self.server.out.read_bytes(picture),
                       PICTURE_TYPES[Path(picture).suffix.lower()])

    do_HEAD = do_GET

    def _overrides(self) -> list[dict[str, Any]]:
        return [e.model_dump(mode="json") for e in read_overrides(self.server.out)]

    def _refusal(self) -> str | None:
        """Why this POST may not change anything, or None."""
        port = self.server.server_address[1]
        if self.headers.get("Host") not in (f"{HOST}:{port}", f"localhost:{port}"):
            return "wrong Host"
        if not secrets.compare_digest(self.headers.get(TOKEN_HEADER, ""), self.server.token):
            return "missing or wrong token: reload the page"
        if self.headers.get_content_type() != "application/json":
            return "expected application/json"
        return None

    def do_POST(self) -> None:
        if urlsplit(self.path).path != API_URL:
            self._not_found()
            return
        length = int(self.headers.get("Content-Length") or 0)
        refusal = self._refusal() or ("body too large" if length > MAX_BODY else None)
        if refusal is not None:
            self._json(HTTPStatus.FORBIDDEN, {"error": refusal})
            return
        try:
            entry = json.loads(self.rfile.read(length) or b"null")
            self._apply(entry)
        except (ValueError, TypeError, KeyError, OverridesError) as exc:
            self._json(HTTPStatus.BAD_REQUEST, {"error": str(exc)})
            return
        self._json(HTTPStatus.OK, {"overrides": self._overrides()})

    def _apply(self, entry: dict[str, Any]) -> None:
        video, shot = str(entry["video"]), entry.get("shot")
        if video not in self.server.shots:
            raise KeyError(f"no video {video} in this run")
        if shot is not None and (type(shot) is not int or shot not in self.server.shots[video]):
            raise ValueError(f"video {video} has no shot {shot!r}")
        verdict = entry.get("verdict")
        note = str(entry.get("note") or "")[:2000]
        set_override(self.server.out, video, shot, verdict, note)
        log.info("review: %s shot %s: %s", video, shot, verdict or "cleared")


def serve(out: OutStore, tables: Tables, port: int, ready: Any = print,
          selection: Selection = EVERY_SHOT) -> None:
    """Serve until interrupted; `ready(url)` is told where; the page holds the `selection`."""
    server = ReviewServer(out, tables, port, selection)
    ready(server.url)
    try:
        server.serve_forever()
    finally:
        server.server_close()
