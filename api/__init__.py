"""HTTP and WebSocket scoring service for bci-brake models (``create_app``; ``bci-brake serve`` runs it)."""

__all__ = ["create_app"]


def __getattr__(name: str):
    # imported on first use: `bci-brake --help` registers `serve` from api.cli and must not load the whole service
    if name == "create_app":
        from .app import create_app

        return create_app
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
