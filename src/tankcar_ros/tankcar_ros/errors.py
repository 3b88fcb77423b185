"""The error of the tankcar_ros helpers (and of the nodes built on them)."""
from __future__ import annotations

__all__ = ['NodeError']


class NodeError(RuntimeError):
    """A graph node cannot start or continue; the message names the value, topic or node at fault."""
