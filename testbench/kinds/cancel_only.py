"""``cancel_only``: V_hat = r / g0 through the hysteresis canceller: cancellation feed-forward, no feedback.

Option: ``[controller_options.cancel_only]`` ``canceller`` (``"preisach"``, ``"prandtl_ishlinskii"`` or
``"none"``, which is ``open_loop``).
"""

from __future__ import annotations

from dataclasses import dataclass

from piezobench import defaults as D
from piezobench.testbench.config import config_field
from piezobench.testbench.controllers import CANCELLERS
from piezobench.testbench.kinds.base import ControllerKind

__all__ = ["KIND", "CancelOptions"]


@dataclass(frozen=True)
class CancelOptions:
    """Options of ``cancel_only`` (``[controller_options.cancel_only]``).

    Attributes
    ----------
    canceller : str
        The canceller r / g0 goes through (:data:`~piezobench.testbench.controllers.CANCELLERS`).
    """

    canceller: str = config_field(D.CANCELLER, "string", choices=CANCELLERS, design=False)


KIND = ControllerKind(id="cancel_only", position=40,
                      summary="V_hat = r / g0 through the hysteresis canceller, no feedback", cancels=True,
                      options=CancelOptions)
