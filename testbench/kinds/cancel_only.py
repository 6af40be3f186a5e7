"""``cancel_only``: V_hat = r / g0 through the hysteresis canceller: cancellation feed-forward, no feedback."""

from __future__ import annotations

from piezobench.testbench.kinds.base import ControllerKind

__all__ = ["KIND"]

KIND = ControllerKind(id="cancel_only", position=40,
                      summary="V_hat = r / g0 through the hysteresis canceller, no feedback", cancels=True)
