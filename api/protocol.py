"""uvicorn's httptools protocol with a bound on each request's head (request line and headers).

httptools buffers a header until its end without a bound, so one request with a 200 MiB header, sent before any
key is checked, held that much memory and was then answered (uvicorn bounds the head for h11 only). A head
over :data:`MAX_HEAD_BYTES` is answered 431 with the uniform error body; what the client still sends is read and
dropped, and the connection is closed.
"""

from __future__ import annotations

import orjson
from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

#: Bytes a request's line and headers may take (h11's bound is 16 KiB, common proxies' 8–32 KiB).
MAX_HEAD_BYTES = 64 * 1024
#: Seconds a refused connection is read (and its bytes dropped) before it is closed.
REFUSED_LINGER_S = 5.0


class BoundedHeadProtocol(HttpToolsProtocol):
    """:class:`~uvicorn.protocols.http.httptools_impl.HttpToolsProtocol` that refuses a head over
    :data:`MAX_HEAD_BYTES` (``uvicorn.run(..., http=BoundedHeadProtocol)``).

    A head is counted from the first read after its request began, so the bound holds to within one read (at
    most 256 KiB): a read that ends one request and starts the next is not counted, and no request under the
    bound is refused.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._head_bytes: int | None = 0  # None while no head is being read (a body, or between requests)
        self._refused = False

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._head_bytes = 0

    def on_headers_complete(self) -> None:
        self._head_bytes = None
        super().on_headers_complete()

    def data_received(self, data: bytes) -> None:
        if self._refused:  # read and dropped, so the client can finish sending and read the answer
            return
        in_head = self._head_bytes is not None
        super().data_received(data)
        if in_head and self._head_bytes is not None and not self.transport.is_closing():
            self._head_bytes += len(data)
            if self._head_bytes > MAX_HEAD_BYTES:
                self._refuse()

    def _refuse(self) -> None:
        body = orjson.dumps({"detail": f"headers: expected a request line and headers of at most "
                                       f"{MAX_HEAD_BYTES // 1024} KiB, got more than {self._head_bytes // 1024} KiB",
                             "field": "headers"})  # fmt: skip
        self.transport.write(b"HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-type: application/json\r\n"
                             b"content-length: %d\r\nconnection: close\r\n\r\n%s" % (len(body), body))
        # closing now, with the client's bytes unread, would reset the connection before it reads the answer
        self._refused = True
        self.transport.write_eof()
        self.loop.call_later(REFUSED_LINGER_S, self.transport.close)
