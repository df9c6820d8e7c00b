"""Reading part of a remote video over HTTP, counting every byte, for `--screen`.

PyAV reads a file-like object as it reads a file. Where the server honours range requests (it
answers 206) the object is seekable and fetches only the blocks the demuxer asks for, so a few
seconds from the middle of a video cost the index and those seconds. A server that ignores them
(it answers 200 with the whole body, as Python's own http.server does) gives a stream that can
only be read from its start; the object then says it is not seekable, and FFmpeg reads it as a
pipe. Either way `bytes_read` is what came over the wire.
"""

from __future__ import annotations

import io
import threading
import urllib.request
from typing import Any

BLOCK = 128 * 1024   # one range request; PyAV reads 32 KiB at a time


class ReadCancelled(Exception):
    """The fetch was interrupted while a screen was reading."""


def _request(url: str, headers: dict[str, str] | None, first: int, last: int | None
             ) -> urllib.request.Request:
    wanted = f"bytes={first}-{'' if last is None else last}"
    return urllib.request.Request(url, headers={**(headers or {}), "Range": wanted})


def open_remote(url: str, headers: dict[str, str] | None = None, timeout_s: float = 30.0,
                stop: threading.Event | None = None) -> RangeReader | StreamReader:
    """A reader of `url`: seekable where the server serves ranges, from the start otherwise.
    Its first request asks for the first block, which both kinds keep."""
    response = urllib.request.urlopen(_request(url, headers, 0, BLOCK - 1), timeout=timeout_s)
    if response.status == 206:
        total = _total_size(response.headers.get("Content-Range"))
        first = response.read()
        response.close()
        return RangeReader(url, headers, timeout_s, total, first, stop)
    return StreamReader(response, _int(response.headers.get("Content-Length")), stop)


def serves_ranges(url: str, headers: dict[str, str] | None = None, timeout_s: float = 30.0
                  ) -> bool:
    """Whether the server answers a range request with that range (206), not the whole body."""
    with urllib.request.urlopen(_request(url, headers, 0, 0), timeout=timeout_s) as answer:
        return answer.status == 206


def _total_size(content_range: str | None) -> int | None:
    if not content_range or "/" not in content_range:
        return None
    return _int(content_range.rsplit("/", 1)[1])


def _int(text: str | None) -> int | None:
    try:
        return int(text) if text is not None else None
    except ValueError:
        return None


class RangeReader(io.RawIOBase):
    """A seekable view of a remote file, a block per range request, each block fetched once."""

    def __init__(self, url: str, headers: dict[str, str] | None, timeout_s: float,
                 size: int | None, first_block: bytes, stop: threading.Event | None) -> None:
        super().__init__()
        self.url, self.headers, self.timeout_s, self.size = url, headers, timeout_s, size
        self.stop = stop
        self.position = 0
        self.blocks: dict[int, bytes] = {0: first_block}
        self.bytes_read = len(first_block)
        self.requests = 1

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def whole(self) -> bytes | None:
        """The whole file, where every block of it has been read (a short video)."""
        if self.size is None or len(self.blocks) * BLOCK < self.size:
            return None
        data = b"".join(self.blocks[i] for i in range(len(self.blocks)) if i in self.blocks)
        return data if len(data) == self.size else None

    def tell(self) -> int:
        return self.position

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        if whence == io.SEEK_END:
            if self.size is None:
                raise OSError("the server gives no size")
            offset += self.size
        elif whence == io.SEEK_CUR:
            offset += self.position
        self.position = max(0, offset)
        return self.position

    def read(self, n: int = -1) -> bytes:
        if self.size is not None:
            n = self.size - self.position if n < 0 else min(n, self.size - self.position)
        if n <= 0:
            return b""
        out = bytearray()
        while len(out) < n:
            index, at = divmod(self.position, BLOCK)
            block = self._block(index)
            piece = block[at:at + n - len(out)]
            if not piece:
                break
            out += piece
            self.position += len(piece)
        return bytes(out)

    def readinto(self, buffer: Any) -> int:
        data = self.read(len(buffer))
        buffer[:len(data)] = data
        return len(data)

    def _block(self, index: int) -> bytes:
        if index not in self.blocks:
            if self.stop is not None and self.stop.is_set():
                raise ReadCancelled("interrupted")
            first = index * BLOCK
            with urllib.request.urlopen(_request(self.url, self.headers, first,
                                                 first + BLOCK - 1),
                                        timeout=self.timeout_s) as answer:
                self.blocks[index] = answer.read()
            self.bytes_read += len(self.blocks[index])
            self.requests += 1
        return self.blocks[index]


class StreamReader(io.RawIOBase):
    """A remote file read from its start only (the server ignored the range asked for)."""

    def __init__(self, response: Any, size: int | None, stop: threading.Event | None) -> None:
        super().__init__()
        self.response, self.size, self.stop = response, size, stop
        self.bytes_read = 0
        self.requests = 1

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return False

    def read(self, n: int = -1) -> bytes:
        if self.stop is not None and self.stop.is_set():
            raise ReadCancelled("interrupted")
        data = self.response.read(n if n >= 0 else None)
        self.bytes_read += len(data)
        return data

    def readinto(self, buffer: Any) -> int:
        data = self.read(len(buffer))
        buffer[:len(data)] = data
        return len(data)

    def close(self) -> None:
        self.response.close()
        super().close()


def read_all(url: str, headers: dict[str, str] | None, timeout_s: float) -> bytes:
    """A whole (small) file: an HLS playlist or segment."""
    request = urllib.request.Request(url, headers=headers or {})
    with urllib.request.urlopen(request, timeout=timeout_s) as answer:
        return answer.read()
