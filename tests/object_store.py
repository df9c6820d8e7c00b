"""An S3 endpoint on 127.0.0.1 for the object-storage tests: moto's ThreadedMotoServer behind a
small WSGI layer that counts the bytes each GET sends (the range-read test's measure) and can
answer PUTs with errors (the write-fault tests). s3fs reaches it from AWS_ENDPOINT_URL and the
AWS_* credentials alone, as a user's would reach a real one."""

from __future__ import annotations

import logging
import os
import threading
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from moto.moto_server.threaded_moto_server import ThreadedMotoServer
from moto.moto_server.werkzeug_app import (
    DomainDispatcherApplication,
    MotoRequestHandler,
    create_backend_app,
)
from werkzeug.serving import make_server

# Test credentials: never a real one. The tests check that none of them lands in OUT.
CREDENTIALS = {"AWS_ACCESS_KEY_ID": "wsvdtestkeyid", "AWS_SECRET_ACCESS_KEY": "wsvdtestsecret",
               "AWS_DEFAULT_REGION": "us-east-1"}


class S3Server(ThreadedMotoServer):
    """moto's S3 on 127.0.0.1 (a free port), counting what it serves and failing on demand."""

    def __init__(self) -> None:
        super().__init__(ip_address="127.0.0.1", port=0, verbose=False)
        self.bytes_sent: Counter[str] = Counter()  # by request path, GET responses' bodies
        self.failures: list[tuple[str, str, str]] = []  # (method, path part, status) to answer
        self._lock = threading.Lock()

    @property
    def endpoint(self) -> str:
        host, port = self.get_host_and_port()
        return f"http://{host}:{port}"

    def _server_entry(self) -> None:
        app = DomainDispatcherApplication(create_backend_app)
        self._server = make_server(self._ip_address, self._port, self._middleware(app), True,
                                   request_handler=MotoRequestHandler)
        self._server_ready_event.set()
        self._server.serve_forever()

    def _middleware(self, app: Any) -> Any:
        def counted(environ: dict, start_response: Any) -> Any:
            method, path = environ["REQUEST_METHOD"], environ.get("PATH_INFO", "")
            with self._lock:
                failure = next((f for f in self.failures if f[0] == method and f[1] in path),
                               None)
                if failure is not None:
                    self.failures.remove(failure)
            if failure is not None:
                code = failure[2].split()[0]
                start_response(failure[2], [("Content-Type", "application/xml")])
                name = "SlowDown" if code == "503" else "InternalError"
                return [f"<Error><Code>{name}</Code><Message>test</Message></Error>".encode()]
            body = b"".join(app(environ, start_response))
            if method == "GET":
                with self._lock:
                    self.bytes_sent[path] += len(body)
            return [body]

        return counted

    def fail(self, method: str, path_part: str, status: str, times: int = 1) -> None:
        """The next `times` requests of `method` whose path holds `path_part` get `status`."""
        with self._lock:
            self.failures += [(method, path_part, status)] * times


def clear_s3fs_instances() -> None:
    """s3fs keeps one filesystem per set of arguments, whatever endpoint it was made for."""
    import s3fs

    s3fs.S3FileSystem.clear_instance_cache()


@contextmanager
def s3_server() -> Iterator[S3Server]:
    """A started server, with the environment pointing s3fs at it (restored afterwards)."""
    logging.getLogger("werkzeug").setLevel(logging.ERROR)
    server = S3Server()
    server.start()
    saved = {k: os.environ.get(k) for k in [*CREDENTIALS, "AWS_ENDPOINT_URL"]}
    os.environ.update(CREDENTIALS, AWS_ENDPOINT_URL=server.endpoint)
    clear_s3fs_instances()
    try:
        yield server
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        clear_s3fs_instances()
        server.stop()
