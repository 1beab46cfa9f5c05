"""Routers, one per concern: health (probes, metrics), models (cards), score (REST), stream (WebSocket)."""
