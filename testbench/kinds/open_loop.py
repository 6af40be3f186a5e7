"""``open_loop``: V = r / g0, the static inverse of the design model's gain; no feedback, no canceller."""

from __future__ import annotations

from piezobench.testbench.kinds.base import ControllerKind

__all__ = ["KIND"]

KIND = ControllerKind(id="open_loop", position=30,
                      summary="V = r / g0 (the design model's static gain), no feedback", default=True)
