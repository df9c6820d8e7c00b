"""A video site of the tests' own, on 127.0.0.1: what `wsvdcurate fetch` meets on the web.

Routes serve bytes with HTTP range support (as real sites and CDNs do), fail with a status, stall
or drop the connection halfway; every request is logged with its Range header and the bytes sent,
so a test can tell a resumed or partial download from a whole one. Nothing here reaches any other
address: the server binds 127.0.0.1 and the tests fetch only its URLs.
"""

from __future__ import annotations

import contextlib
import threading
import time
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import av
import numpy as np

BLOCK = 16 * 1024


@dataclass
class Route:
    body: bytes = b""
    content_type: str = "video/mp4"
    status: int = 200
    stall_s: float = 0.0        # sleep after the headers, before the body
    drop_after: int | None = None  # close the connection after this many body bytes
    pace_s: float = 0.0         # pause after each block: what a client abandons stays unsent
    ranges: bool = True         # False: a Range header is ignored (200, the whole body), as
    # Python's own http.server does


@dataclass
class Request:
    path: str
    range: str | None
    sent: int


@dataclass
class VideoSite:
    routes: dict[str, Route] = field(default_factory=dict)
    requests: list[Request] = field(default_factory=list)
    server: ThreadingHTTPServer | None = None

    @property
    def base(self) -> str:
        assert self.server is not None
        return f"http://127.0.0.1:{self.server.server_address[1]}"

    def url(self, path: str) -> str:
        return self.base + path

    def bytes_sent(self, path: str) -> int:
        return sum(r.sent for r in self.requests if r.path == path)

    def start(self) -> VideoSite:
        site = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *args: object) -> None:  # quiet
                pass

            def do_HEAD(self) -> None:
                self._answer(head=True)

            def do_GET(self) -> None:
                self._answer(head=False)

            def _answer(self, head: bool) -> None:
                route = site.routes.get(self.path.split("?")[0])
                if route is None:
                    route = Route(b"<html><body>Not Found</body></html>", "text/html", 404)
                if route.status != 200:
                    sent = self._send(route.status, route.content_type, route.body, head)
                    site.requests.append(Request(self.path, None, sent))
                    return
                body, status, extra = route.body, 200, {"Accept-Ranges": "bytes"}
                if not route.ranges:
                    extra = {}
                asked = self.headers.get("Range")
                if asked and asked.startswith("bytes=") and route.ranges:
                    first, _, last = asked[6:].partition("-")
                    start = int(first or 0)
                    stop = min(int(last) + 1 if last else len(body), len(body))
                    extra["Content-Range"] = f"bytes {start}-{stop - 1}/{len(body)}"
                    body, status = body[start:stop], 206
                sent = self._send(status, route.content_type, body, head, extra, route)
                site.requests.append(Request(self.path, asked, sent))

            def _send(self, status: int, content_type: str, body: bytes, head: bool,
                      extra: dict[str, str] | None = None, route: Route | None = None) -> int:
                self.send_response(status)
                self.send_header("Content-Type", content_type)
                self.send_header("Content-Length", str(len(body)))
                for k, v in (extra or {}).items():
                    self.send_header(k, v)
                self.end_headers()
                if head:
                    return 0
                if route is not None and route.stall_s:
                    time.sleep(route.stall_s)
                if route is not None and route.drop_after is not None:
                    self.wfile.write(body[:route.drop_after])
                    self.wfile.flush()
                    self.close_connection = True
                    with contextlib.suppress(OSError):
                        self.connection.shutdown(2)
                    return min(len(body), route.drop_after)
                return self._write(body, route.pace_s if route is not None else 0.0)

            def _write(self, body: bytes, pace_s: float) -> int:
                """The body in blocks; the bytes the client took before it hung up."""
                sent = 0
                try:
                    for at in range(0, len(body), BLOCK):
                        self.wfile.write(body[at:at + BLOCK])
                        sent += len(body[at:at + BLOCK])
                        if pace_s:
                            time.sleep(pace_s)
                except (BrokenPipeError, ConnectionResetError):
                    self.close_connection = True
                return sent

        class Server(ThreadingHTTPServer):
            daemon_threads = True

            def handle_error(self, request: object, client_address: object) -> None:
                pass  # a client that hangs up mid-answer is what some routes are for

        self.server = Server(("127.0.0.1", 0), Handler)
        threading.Thread(target=self.server.serve_forever, daemon=True).start()
        return self

    def stop(self) -> None:
        if self.server is not None:
            self.server.shutdown()
            self.server.server_close()


def moving_clip(path: Path, seconds: float, fps: int = 24, size: tuple[int, int] = (320, 180),
                container: str = "mp4", gop: int = 24, options: dict[str, str] | None = None
                ) -> Path:
    """A clip of bars moving a few pixels a frame, a key frame every `gop` frames, encoded with
    libx264; an MP4 has its index first (`faststart`), as web video does."""
    width, height = size
    options = options or ({"movflags": "faststart"} if container == "mp4" else {})
    with av.open(str(path), "w", format=container, options=options) as out:
        stream = out.add_stream("libx264", rate=fps)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        stream.options = {"g": str(gop), "keyint_min": str(gop), "preset": "veryfast"}
        x = np.arange(width)
        for i in range(round(seconds * fps)):
            row = (((x + 3 * i) // 16) % 2 * 200 + 30).astype(np.uint8)
            image = np.repeat(np.repeat(row[None, :, None], height, 0), 3, 2)
            for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return path


def hls_routes(folder: Path, seconds: float, segment_s: float = 2.0, prefix: str = "/hls",
               size: tuple[int, int] = (320, 180)) -> dict[str, Route]:
    """An HLS stream written by FFmpeg's own HLS muxer: `playlist.m3u8` and its MPEG-TS
    segments of `segment_s` seconds, each starting with a key frame."""
    folder.mkdir(parents=True, exist_ok=True)
    moving_clip(folder / "playlist.m3u8", seconds, size=size, container="hls",
                gop=round(24 * segment_s),
                options={"hls_time": f"{segment_s:g}", "hls_list_size": "0"})
    routes = {f"{prefix}/{p.name}": Route(p.read_bytes(), "video/mp2t") for p in
              folder.glob("*.ts")}
    routes[f"{prefix}/playlist.m3u8"] = Route((folder / "playlist.m3u8").read_bytes(),
                                              "application/vnd.apple.mpegurl")
    return routes


def hls_master_routes(folder: Path, seconds: float, heights: list[int], prefix: str = "/multi"
                      ) -> dict[str, Route]:
    """A master playlist offering the stream at several heights (16:9), as sites serve it."""
    routes: dict[str, Route] = {}
    lines = ["#EXTM3U"]
    for height in heights:
        width = height * 16 // 9 // 2 * 2
        routes |= hls_routes(folder / f"{height}p", seconds, prefix=f"{prefix}/{height}p",
                             size=(width, height))
        lines += [f"#EXT-X-STREAM-INF:BANDWIDTH={height * 2000},RESOLUTION={width}x{height}",
                  f"{height}p/playlist.m3u8"]
    routes[f"{prefix}/master.m3u8"] = Route(("\n".join(lines) + "\n").encode(),
                                            "application/vnd.apple.mpegurl")
    return routes


# -- a YouTube-like site, offline: yt-dlp extractors whose info dicts are the test's fixtures ----
BOT_CHECK = ("Sign in to confirm you\u2019re not a bot. Use --cookies-from-browser or --cookies "
             "for the authentication. See https://github.com/yt-dlp/yt-dlp/wiki/FAQ")


def tube_extractors(site: VideoSite, videos: dict[str, dict | str]) -> tuple[type, type]:
    """A video extractor for `SITE/watch?v=ID` and a search extractor (`tubesearchN:QUERY`, the
    videos in order), as yt-dlp's own YouTube ones are: they return `videos[ID]`, an info dict
    whose formats point at `site`, or raise the error `videos[ID]` names (a bot check). They go
    through yt-dlp's own processing (format selection, download) as a live extractor's result
    does, and reach nothing but `site`. `seen` collects the params each extraction ran with."""
    from yt_dlp.extractor.common import InfoExtractor, SearchInfoExtractor
    from yt_dlp.utils import ExtractorError

    seen: list[dict] = []

    class TubeIE(InfoExtractor):
        IE_NAME = "tube"
        _VALID_URL = r"http://127\.0\.0\.1:\d+/watch\?v=(?P<id>[\w-]+)"

        def _real_extract(self, url: str) -> dict:
            video_id = self._match_id(url)
            seen.append({k: self.get_param(k) for k in (
                "cookiefile", "cookiesfrombrowser", "sleep_interval_requests",
                "sleep_interval")})
            fixture = videos[video_id]
            if fixture == "bot_check":
                raise ExtractorError(BOT_CHECK, expected=True)
            return {"id": video_id, "webpage_url": url, **fixture}

    class TubeSearchIE(SearchInfoExtractor):
        IE_NAME = "tube:search"
        _SEARCH_KEY = "tubesearch"

        def _search_results(self, query: str):
            for video_id, fixture in videos.items():
                title = fixture.get("title") if isinstance(fixture, dict) else None
                yield self.url_result(site.url(f"/watch?v={video_id}"), TubeIE, video_id, title)

    TubeIE.seen = seen
    return TubeIE, TubeSearchIE


def tube_format(format_id: str, path: str, site: VideoSite, height: int, note: str,
                **fields: object) -> dict:
    """One entry of a YouTube-like format list: a video-only MP4 on `site`, as YouTube's
    adaptive formats are (`note`: its format_note, e.g. `1080s, mesh` for a stereo VR one)."""
    return {"format_id": format_id, "url": site.url(path), "ext": "mp4", "protocol": "http",
            "vcodec": "avc1.640028", "acodec": "none", "height": height,
            "width": height * 16 // 9, "format_note": note, **fields}
