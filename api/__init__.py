"""HTTP and WebSocket scoring service for bci-brake models (``create_app``; ``bci-brake serve`` runs it)."""

from .app import create_app

__all__ = ["create_app"]
