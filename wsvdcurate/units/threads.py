"""The threads inside a unit: samples worked on a thread per core (`on_cores`), frames decoded
ahead of the matching (`prefetched`) and files written behind it (`FrameWriter`)."""

from __future__ import annotations

import os
import queue
import threading
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

T = TypeVar("T")


def on_cores(work: Callable[[np.ndarray], T], samples: Sequence[np.ndarray],
              threads: int | None = None) -> list[T]:
    """`work` of each sample, on `threads` threads, by default one per core (OpenCV and numpy
    let go of the GIL)."""
    threads = min(len(samples), threads or os.cpu_count() or 1)
    if threads <= 1:
        return [work(sample) for sample in samples]
    with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="wsvd-samples") as pool:
        return list(pool.map(work, samples))


PREFETCH_FRAMES = 2  # frames decoded ahead of the matching (the memory it costs)


_END = object()


def prefetched(items: Iterator[T], depth: int) -> Iterator[T]:
    """`items`, produced on a thread of their own up to `depth` ahead: the next frames decode
    while this one is matched (FFmpeg and swscale release the GIL). The producer's error is
    raised here, where it would have been; leaving early stops the producer."""
    ready: queue.Queue[Any] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(item: Any) -> bool:
        while not stop.is_set():
            try:
                ready.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in items:
                if not put(item):
                    return
            put(_END)
        except BaseException as exc:  # handed to the consumer, raised there
            put(_Raised(exc))
        finally:
            close = getattr(items, "close", None)
            if close is not None:
                close()  # on this thread: the decoder is closed where it ran

    producer = threading.Thread(target=produce, name="wsvd-decode", daemon=True)
    producer.start()
    try:
        while (item := ready.get()) is not _END:
            if isinstance(item, _Raised):
                raise item.exc
            yield item
    finally:
        stop.set()
        producer.join()


@dataclass(frozen=True)
class _Raised:
    exc: BaseException


class FrameWriter:
    """Writes a chunk's files on a thread of their own, so that the matching never waits on
    compression and disk: an EXR costs about as much as a DIS flow. At most `pending` writes
    wait (the frames they hold are the memory it costs), 0 to write in line; leaving the block
    waits for all of them and raises the first write's error, as writing in line would have."""

    PENDING = 4

    def __init__(self, pending: int = PENDING) -> None:
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="wsvd-writer")
        self._pending: deque[Future[Any]] = deque()
        self._limit = pending

    def submit(self, write: Callable[..., T], *args: Any) -> Future[T]:
        """`write(*args)` on the writer's thread (in line if `pending` is 0): its future."""
        if self._limit <= 0:
            done: Future[T] = Future()
            done.set_result(write(*args))
            return done
        while len(self._pending) >= self._limit:
            self._pending.popleft().result()
        self._pending.append(self._pool.submit(write, *args))
        return self._pending[-1]

    def __enter__(self) -> FrameWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            while self._pending:
                self._pending.popleft().result()
        finally:
            self._pool.shutdown(wait=True, cancel_futures=True)
