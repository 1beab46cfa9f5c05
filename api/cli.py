"""``bci-brake serve``: the HTTP/WebSocket scoring service under uvicorn.

The command lives with the service, not in :mod:`bci_brake` (which never imports :mod:`api`): the package
declares it under the ``bci_brake.commands`` entry points, and the CLI registers every command found there
(:func:`register`).
"""

from __future__ import annotations

import contextlib
import errno
import os
import signal
import threading
from pathlib import Path

import typer

from bci_brake.validation import ValidationError, check_api_key

#: Seconds an idle keep-alive connection stays open (uvicorn's default of 5 s makes polling clients reconnect).
KEEP_ALIVE_S = 75
#: Incoming WebSocket messages buffered per connection while its handler is busy.
WS_MAX_QUEUE = 4
#: Largest --max-body-mb: a request body is read into memory whole.
MAX_BODY_MB = 1024.0


def _check_port_free(host: str, port: int) -> None:
    """Refuse a port another process listens on, in one line (uvicorn would log it and exit with status 3)."""
    import socket

    try:
        family, _, _, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
    except socket.gaierror as exc:
        raise ValidationError(f"--host: expected an address or a resolvable name, got {host!r} ({exc})") from None
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as uvicorn binds: TIME_WAIT is no conflict
        try:
            probe.bind(address)  # the resolved address, an IPv6 scope (%eth0) included
        except OSError as exc:
            if exc.errno == errno.EADDRNOTAVAIL:  # no interface has this address: the host is wrong, not the port
                raise ValidationError(f"--host: expected an address of this machine, got {host} "
                                      f"({exc.strerror or exc})") from None
            raise ValidationError(f"--port: expected a free port on {host}, got {port} ({exc.strerror or exc})") from None


def serve(
    registry: Path = typer.Option(Path("models/registry"), help="Directory of <name>/<version>/ model bundles."),
    host: str = typer.Option("127.0.0.1", help="Interface to listen on; non-loopback needs --api-key or --insecure."),
    port: int = typer.Option(8000, help="TCP port."),
    api_key: str = typer.Option(
        None, envvar="BCI_BRAKE_API_KEY", show_default=False,
        help="Key every /v1 route requires (Authorization: Bearer KEY or X-API-Key: KEY).",
    ),
    workers: int = typer.Option(1, min=1, help="Worker processes (each loads the registry and keeps its own metrics)."),
    insecure: bool = typer.Option(False, "--insecure", help="Allow a non-loopback --host without an API key."),
    max_body_mb: float = typer.Option(16.0, min=0.001, help="Largest request body in MiB (larger: 413)."),
    access_log: bool = typer.Option(True, "--access-log/--no-access-log",
                                    help="Log one line per request (uvicorn's access log)."),
) -> None:
    """Serve the models of a registry over HTTP (REST scoring) and WebSocket (streaming)."""
    from api.security import is_loopback  # here: importing api.cli (every bci-brake command) loads no FastAPI

    if not 0 <= port <= 65535:
        raise ValidationError(f"--port: expected 0 to 65535, got {port}")
    if not max_body_mb <= MAX_BODY_MB:  # NaN and inf too
        raise ValidationError(f"--max-body-mb: expected at most {MAX_BODY_MB:g} MiB, got {max_body_mb!r}")
    try:  # here, not in each worker: a worker's refusal would be a traceback, respawned
        check_api_key(api_key)
    except ValidationError as exc:
        from bci_brake.cli import as_option_error  # here: bci_brake.cli loads this module as a command

        raise as_option_error(exc, ("api_key",)) from None
    # `--api-key "$KEY"` with KEY unset would otherwise serve every /v1 route without a key, unnoticed
    if api_key is not None and not api_key:
        raise ValidationError("--api-key: expected a non-empty key, got an empty one (leave --api-key out to serve "
                              "without a key)")
    if not is_loopback(host) and not api_key and not insecure:
        raise ValidationError(f"--host: expected a loopback address without --api-key, got {host} (give --api-key, "
                              "set BCI_BRAKE_API_KEY, or pass --insecure)")
    _check_port_free(host, port)
    import uvicorn

    from api.app import DEFAULT_MAX_CHUNK_BYTES, ENV_API_KEY, ENV_HOST, ENV_MAX_BODY, ENV_REGISTRY, create_app

    max_body_bytes = int(max_body_mb * 1024 * 1024)
    if registry.exists() and not registry.is_dir():
        raise ValidationError(f"--registry: expected a directory of <name>/<version>/ bundles, got a file {registry}")
    if not registry.is_dir():
        typer.echo(f"warning: registry {registry} does not exist; serving no models (/readyz answers 503)", err=True)
    # WebSocket messages are bounded by the protocol layer too, so a client cannot queue large messages
    # (uvicorn's defaults: 32 of 16 MiB) while its connection's handler is busy scoring. The bound is twice the
    # app's chunk limit, so a chunk just above that limit still reaches the app and gets its error message.
    options = dict(host=host, port=port, timeout_keep_alive=KEEP_ALIVE_S, server_header=False,
                   ws_max_size=2 * DEFAULT_MAX_CHUNK_BYTES, ws_max_queue=WS_MAX_QUEUE, access_log=access_log)
    if workers == 1:
        with _default_sigterm():
            uvicorn.run(create_app(registry=registry, api_key=api_key, max_body_bytes=max_body_bytes, host=host),
                        **options)
        return
    # Worker processes build their own app from the environment (uvicorn needs an import string for that).
    os.environ[ENV_REGISTRY] = str(registry.resolve())
    os.environ[ENV_MAX_BODY] = str(max_body_bytes)
    os.environ[ENV_HOST] = host
    if api_key:
        os.environ[ENV_API_KEY] = api_key
    else:
        os.environ.pop(ENV_API_KEY, None)
    with _default_sigterm():
        uvicorn.run("api.app:create_app_from_env", factory=True, workers=workers, **options)


@contextlib.contextmanager
def _default_sigterm():
    """SIGTERM at its default action while uvicorn serves: uvicorn shuts down gracefully on it and then raises it
    again under the handler it found, so the process ends by the signal (what supervisors such as systemd count as
    a clean stop), not through the CLI's own handler as status 143."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def register(app: typer.Typer) -> None:
    """Add ``serve`` to the ``bci-brake`` typer app (the ``bci_brake.commands`` entry point)."""
    app.command()(serve)
