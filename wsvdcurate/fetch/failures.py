"""What a failed fetch means: a status (records.py) from the site's words, yt-dlp's, the
server's HTTP status or FFmpeg's error, and a message that says what to do where there is
something to do (a bot check: cookies, a slower rate)."""

from __future__ import annotations

import re

import av

from .records import FetchStatus

BOT_CHECK_HINT = ("the site asks for a bot check: pass --cookies FILE or --cookies-from-browser "
                  "BROWSER, slow down (--sleep 10, --max-per-hour 60), and run it again later")

_PATTERNS: list[tuple[FetchStatus, re.Pattern[str]]] = [(status, re.compile(p, re.I)) for
                                                        status, p in [
    ("blocked", r"confirm you.?re not a (bot|robot)|http error 429|too many requests"
                r"|rate[- ]limit"),
    ("not_video", r"unsupported url|no video formats found|no suitable formats"
                  r"|requested format is not available"),
    ("forbidden", r"http error 40[13]|http error 451|sign in to confirm your age|age[- ]restrict"
                  r"|not available in your country|geo[- ]?restrict|members[- ]only"
                  r"|join this channel"),
    ("unavailable", r"http error 40[4]|http error 410|video unavailable|private video"
                    r"|has been removed|no longer available|account .* terminated"),
    ("server_error", r"http error 5\d\d"),
    ("truncated", r"bytes read, \d+ more expected|content too short|incomplete ?read"
                  r"|downloaded file is empty|did not get any data"),
    ("timeout", r"timed? ?out"),
    ("network_error", r"connection|network|resolve|unreachable|remote end closed|eof occurred"
                      r"|name or service|temporary failure|ssl"),
]]
_HTTP_STATUS: dict[int, FetchStatus] = {401: "forbidden", 403: "forbidden", 451: "forbidden",
                                        404: "unavailable", 410: "unavailable",
                                        429: "blocked"}


def classify(exc: BaseException) -> tuple[FetchStatus, str]:
    """A status and a message for a failed fetch; a bot check's says what to do."""
    status, message = _classified(exc)
    if status == "blocked":
        message = f"{message} -- {BOT_CHECK_HINT}"
    return status, message


def _classified(exc: BaseException) -> tuple[FetchStatus, str]:
    message = _clean(str(getattr(exc, "msg", None) or exc))
    cause = getattr(exc, "exc_info", None)
    cause = cause[1] if cause else exc
    status_code = getattr(cause, "status", None)
    if isinstance(status_code, int):
        if status_code in _HTTP_STATUS:
            return _HTTP_STATUS[status_code], message
        if status_code >= 500:
            return "server_error", message
    if isinstance(cause, TimeoutError):
        return "timeout", message
    if type(cause).__name__ in {"UnsupportedError"}:
        return "not_video", message
    if type(cause).__name__ == "GeoRestrictedError":
        return "forbidden", message
    if isinstance(exc, av.error.HTTPNotFoundError | av.error.HTTPForbiddenError):
        return ("unavailable" if isinstance(exc, av.error.HTTPNotFoundError) else "forbidden",
                message)
    for status, pattern in _PATTERNS:
        if pattern.search(message):
            return status, message
    return "error", message


def _clean(message: str) -> str:
    message = re.sub(r"\x1b\[[0-9;]*m", "", message).strip()
    return re.sub(r"^ERROR:\s*", "", message)
