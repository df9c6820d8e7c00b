"""What a worker process keeps between units: its thread count (set once by the executor), its
flow backends (a model loads once per worker and configuration) and its text detector, and
the checks the run makes of a recipe's flow before any unit runs.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

import cv2
from threadpoolctl import threadpool_limits

from .. import outputs
from ..flow import FlowBackend, create_backend
from ..recipe import FlowConfig, Recipe
from ..video import (
    set_decode_threads,
)

log = logging.getLogger("wsvdcurate")
_BACKENDS: dict[str, FlowBackend] = {}


_TEXT: dict[int, Any] = {}  # the text detector, by its max_side


_TEXT_LOCK = threading.Lock()


WORKER = {"threads": 1}


def set_worker_threads(threads: int) -> None:
    """The threads this worker may use: OpenCV, the FFmpeg decoder, OpenImageIO, numpy's BLAS
    and each model (onnxruntime flow, text detector), so that N workers share the cores instead
    of fighting. (Uncapped, OpenBLAS runs a spinning thread per core in every worker: the sgbm
    backend's misalignment fit made 2 workers 1.8x slower.)"""
    WORKER["threads"] = max(1, threads)
    threadpool_limits(WORKER["threads"])
    cv2.setNumThreads(WORKER["threads"])
    set_decode_threads(WORKER["threads"])
    outputs.set_threads(WORKER["threads"])


def flow_backend(cfg: FlowConfig, threads: int | None = None) -> FlowBackend:
    """One backend per worker and configuration (models load once)."""
    key = cfg.model_dump_json()
    if key not in _BACKENDS:
        _BACKENDS[key] = create_backend(cfg.backend, threads=threads or WORKER["threads"],
                                        **_backend_options(cfg))
    return _BACKENDS[key]


def _backend_options(cfg: FlowConfig) -> dict[str, Any]:
    """The backend's options from the recipe; DIS also takes the recipe's preset."""
    options = dict(cfg.options)
    if cfg.backend == "dis":
        options.setdefault("preset", cfg.preset)
    return options


def check_flow(cfg: FlowConfig, temporal: bool = False) -> None:
    """Build the backend once and drop it, so that a bad spec or model fails before any video
    does (raises ValueError: UnknownBackendError, FlowModelError, or bad options). A temporal
    flow must be a flow: a stereo model matches along rows only."""
    try:
        backend = create_backend(cfg.backend, threads=1, **_backend_options(cfg))
    except TypeError as exc:  # an option the backend does not take
        raise ValueError(f"flow backend {cfg.backend!r}: {exc}") from exc
    signature = getattr(backend, "signature", None)
    if temporal and signature is not None and signature.kind == "stereo":
        raise ValueError(f"{cfg.backend} is a stereo model ({signature.kind_reason}): the motion "
                         "between frames needs a flow model (two-channel output) or 'dis'")


def flow_uses_gpu(recipe: Recipe) -> bool:
    """Whether a flow of the recipe runs on a GPU: an ONNX model given an execution provider
    other than the CPU's (`[flow.options] providers`)."""
    for cfg in (recipe.flow, recipe.frames.temporal_flow):
        providers = cfg.options.get("providers") or []
        if cfg.backend.startswith("onnx:") and any(p != "CPUExecutionProvider" for p in providers):
            return True
    return False


def flow_provenance(cfg: FlowConfig) -> dict[str, Any] | None:
    """The provenance of the backend for cfg if this worker has run it, else None."""
    backend = _BACKENDS.get(cfg.model_dump_json())
    return backend.provenance() if backend is not None else None


def text_detector(max_side: int) -> Any:
    """This worker's text detector with its model loaded, once (under a lock: it may be loading
    on `preload_text_detector`'s thread)."""
    from ..stages.text import TextDetector

    with _TEXT_LOCK:
        if max_side not in _TEXT:
            detector = TextDetector(threads=WORKER["threads"], max_side=max_side)
            detector.load()
            _TEXT[max_side] = detector
        return _TEXT[max_side]


def preload_text_detector(recipe: Recipe) -> None:
    """Load the text model on a thread of its own while the decode pass runs, where the shots'
    checks will need it (its imports and model take 3-4 s a process, which the first shot's
    check would otherwise wait for). A failure here is left to the checks, which load it again
    and report it."""
    if not recipe.text.enabled or recipe.text.max_side in _TEXT:
        return

    def load() -> None:
        try:
            text_detector(recipe.text.max_side)
        except Exception:  # reported by the check that needs it
            log.debug("preloading the text model failed; the checks load it", exc_info=True)

    threading.Thread(target=load, name="wsvd-text-model", daemon=True).start()
