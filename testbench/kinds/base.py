"""The controller registry's parts: :class:`ControllerKind`, the registry and the generic block.

See :mod:`piezobench.testbench.kinds` for what a kind declares.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from piezobench import defaults as D
from piezobench.testbench.blocks import Amplifier, DiscreteStateSpace
from piezobench.testbench.controllers import FeedbackController, FeedforwardController

__all__ = ["ControllerKind", "block", "canceller_of", "complete_options", "default_ids", "designed_options", "get",
           "ids", "kinds", "register", "scenario_canceller", "unregister"]


@dataclass(frozen=True)
class ControllerKind:
    """One controller kind (see the module docstring for what each field means).

    Attributes
    ----------
    id : str
        The controller id.
    summary : str
        One line: what the controller does.
    position : int
        Where it is listed among the kinds (lower first): the order of ``ids()`` and of the default set.
    default : bool
        Run when a scenario lists no ``controllers``.
    cancels : bool
        Sits behind the hysteresis canceller (its output is V_hat).
    options : type or None
        Frozen dataclass of its options (``[controller_options.<id>]``); None: it has none.
    moved_options : tuple of str
        Option keys formerly read from ``[plant.design]`` (deprecated there).
    design : callable or None
        ``design(model, options, fs_hz) -> design``; None: a feed-forward ``r / g0``.
    controller : callable or None
        ``controller(design) -> K_d``: the discrete controller (a python-control LTI, or ``(A, B, C, D)``),
        sample time ``1 / fs_hz``, from the tracking error (um) to V_hat or V (V).
    design_modules : tuple of str
        Modules (dotted names) whose bytes define the design: hashed into the design cache key.
    exportable : bool
        Exported as a controller FMU by ``piezobench export-controller`` / ``export-ssp``.
    report_name : str or None
        Key of its entry in the design report; None: no entry.
    report : callable or None
        ``report(design) -> dict``: the design tool's JSON-friendly summary.
    curves : callable or None
        ``curves(design, G0) -> (freq_hz, {label: magnitude})``: robustness curves for report.md.
    mismatch : callable or None
        ``mismatch(options) -> dict``: extra ``mismatch_<key>`` summary columns.
    margin_hint : callable or None
        ``margin_hint(options, delay_samples) -> str``: which of its options to change when its loop keeps
        less than the minimum margins on the truth with ``delay_samples`` of delay (the runner's refusal).
    """

    id: str
    summary: str
    position: int = 100
    default: bool = False
    cancels: bool = False
    options: type | None = None
    moved_options: tuple[str, ...] = ()
    design: Callable[..., Any] | None = None
    controller: Callable[[Any], Any] | None = None
    design_modules: tuple[str, ...] = ()
    exportable: bool = True
    report_name: str | None = None
    report: Callable[[Any], dict] | None = None
    curves: Callable[..., tuple] | None = None
    mismatch: Callable[[Any], dict] | None = None
    margin_hint: Callable[[Any, int], str] | None = None


_KINDS: dict[str, ControllerKind] = {}


def register(kind: ControllerKind) -> ControllerKind:
    """Add a kind to the registry (its id must be new); returns it."""
    if kind.id in _KINDS:
        raise ValueError(f"controller kind {kind.id!r} is registered already")
    if (kind.design is None) != (kind.controller is None):
        raise ValueError(f"controller kind {kind.id!r}: give both design and controller, or neither")
    _KINDS[kind.id] = kind
    return kind


def unregister(kind_id: str) -> None:
    """Remove a kind (a test's own kind, when the test ends)."""
    del _KINDS[kind_id]


def get(kind_id: str) -> ControllerKind | None:
    """The kind of ``kind_id``, or None."""
    return _KINDS.get(kind_id)


def kinds() -> tuple[ControllerKind, ...]:
    """Every registered kind, in registration order."""
    return tuple(_KINDS.values())


def ids() -> tuple[str, ...]:
    """Every registered controller id."""
    return tuple(_KINDS)


def default_ids() -> tuple[str, ...]:
    """The controllers a scenario runs when it lists none (plus its ``[[controller]]`` entries)."""
    return tuple(k.id for k in _KINDS.values() if k.default)


def complete_options(options: tuple, ids=None) -> tuple[tuple[str, Any], ...]:
    """``((id, options), ...)`` of the kinds with options, in registration order: those given
    (``Scenario.controller_options``), the kind's defaults for the others -- every kind (``ids`` None), or
    only the default kinds and those of ``ids``."""
    given = dict(options)
    return tuple((k.id, given.get(k.id) or k.options()) for k in _KINDS.values() if k.options is not None
                 and (ids is None or k.id in given or k.default or k.id in ids))


def designed_options(options: tuple, ids) -> tuple[tuple[str, Any], ...]:
    """The entries of ``options`` (complete, :func:`complete_options`) of the kinds a design set makes for
    the controllers ``ids``: the default kinds and those listed. A kind outside the default set (e.g.
    ``hinf_robust``) is designed only for the scenarios that run it, so that the others do not pay for its
    synthesis."""
    return tuple((name, value) for name, value in options
                 if name in ids or (get(name) is not None and get(name).default))


def canceller_of(kind_id: str, options: Any = None) -> str:
    """The canceller a kind runs behind with its ``options``: their ``canceller`` (default
    :data:`piezobench.defaults.CANCELLER`) if the kind cancels, else "none"."""
    kind = _KINDS.get(kind_id)
    if kind is None or not kind.cancels:
        return "none"
    return getattr(options, "canceller", D.CANCELLER)


def scenario_canceller(scenario, name: str) -> str:
    """The canceller a scenario's runs of controller ``name`` go through: a registered kind's option
    (:func:`canceller_of` on ``scenario.controller_options``), "preisach" for the scenario's own controller with
    ``cancel = true``, else "none"."""
    spec = scenario.controller_spec(name)
    if spec is not None:
        return "preisach" if spec.cancel else "none"
    return canceller_of(name, dict(scenario.controller_options).get(name))


def block(kind_id: str, design, amplifier: Amplifier | None = None, canceller: str | None = None):
    """A fresh controller block of a registered kind on a design (``CompiledDesign`` or ``DesignSet``).

    Feedback on the kind's matrices (``design.feedback[kind_id]``), or the static inverse of the design
    model's gain ``r / g0``; behind a fresh canceller when the kind cancels (modelling ``amplifier``): of
    the kind ``canceller`` (:data:`~piezobench.testbench.controllers.CANCELLERS`; None: the kind's default
    options', "preisach").

    Raises
    ------
    ValueError
        ``kind_id`` is not registered.
    """
    kind = _KINDS.get(kind_id)
    if kind is None:
        raise ValueError(f"unknown controller {kind_id!r}")
    if canceller is None:
        canceller = canceller_of(kind_id, kind.options() if kind.options is not None else None)
    canceller = design.canceller(amplifier, canceller) if kind.cancels else None
    if kind.design is None:
        return FeedforwardController(design.g0_um_per_V, canceller)
    return FeedbackController(DiscreteStateSpace(*design.feedback[kind_id]), canceller)
