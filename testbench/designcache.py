"""Designs as the loop needs them, cached on disk by configuration hash (as the plant FMU is).

A :class:`~piezobench.testbench.design.DesignSet` holds python-control objects; running a scenario needs
only numbers: each feedback controller's discrete matrices, the canceller's Everett table, the design
model's static gain, the truth plant (for its FMU), the design report and the robustness curves. A
:class:`CompiledDesign` holds exactly those, so a warm run loads it from
``<cache>/designs/<key>.pkl`` without importing python-control or designing anything.

The key hashes the plant configuration, the loop rate, the options of every designed controller kind
(:mod:`piezobench.testbench.kinds`) and the bytes of every source and data file the design reads: the
design-model modules (:data:`DESIGN_MODULES`, ``models/`` with its data), each kind's
``design_modules``, and the user's beam, FORC and FMU files of the configuration. An edit of that code or
of any of those files redesigns; an edit of another module (the runner, the report) does not. The cache is
written atomically and a file that cannot be read is ignored and rewritten.

This module imports no design code: :func:`compiled_design` imports :mod:`piezobench.testbench.design`
(and python-control with it) only when it designs, so that a warm run loads its designs without it.
"""

from __future__ import annotations

import hashlib
import importlib.util
import pickle
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from piezobench import defaults as D
from piezobench.atomic import write_bytes_atomic
from piezobench.models.plant import PlantSpec
from piezobench.testbench import kinds
from piezobench.testbench.blocks import Amplifier
from piezobench.testbench.config import PlantConfig, config_hash
from piezobench.testbench.controllers import HysteresisCanceller

__all__ = ["DESIGN_MODULES", "CompiledDesign", "compile_design", "compiled_design", "design_key"]

_FORMAT = 2
#: The modules (dotted names; a package: all its files) a design model is built with: their bytes are hashed
#: into the cache key, with each designed kind's ``ControllerKind.design_modules``.
DESIGN_MODULES = ("piezobench.testbench.design", "piezobench.testbench.config", "piezobench.testbench.controllers",
                  "piezobench.testbench.blocks", "piezobench.testbench.loopanalysis",
                  "piezobench.testbench.experiments", "piezobench.testbench.cosim", "piezobench.testbench.truth",
                  "piezobench.testbench.scenario",
                  "piezobench.testbench.kinds.base", "piezobench.models", "piezobench.defaults")


@dataclass(frozen=True)
class CompiledDesign:
    """The designs of one plant configuration at one loop rate, as numbers.

    Attributes
    ----------
    key : str
        Cache key (:func:`design_key`).
    plant : PlantConfig
        The configuration designed for.
    fs_hz : float
        Loop rate, Hz.
    truth : PlantSpec or None
        The truth plant (what its FMU bakes in); None for a user FMU.
    model : PlantSpec
        The design model (its Everett table drives the canceller).
    feedback : dict
        ``{id: (A, B, C, D)}`` of every designed kind (:mod:`piezobench.testbench.kinds`): discrete
        controllers from the tracking error (um) to V_hat or V (V), sample time ``1 / fs_hz``.
    mismatch : dict
        What the design model gets wrong about the truth.
    report : dict
        JSON-friendly design report (``DesignSet.report()``).
    robustness : tuple
        ``(freq_hz, {label: magnitude})``: the robustness curves of report.md (the H-infinity loop's, Fig 12).
    truth_zoh : tuple
        ``(A, B, C)`` of the truth plant's linear part sampled with a zero-order hold at ``fs_hz``, from
        V_eff (V) to the tip (um): what the closed-loop poles of a run are computed on (for a user FMU, whose
        model is unknown, the identified design model's).
    """

    key: str
    plant: PlantConfig
    fs_hz: float
    truth: PlantSpec | None
    model: PlantSpec
    feedback: dict
    mismatch: dict
    report: dict
    robustness: tuple = field(repr=False)
    truth_zoh: tuple = field(repr=False)

    @property
    def g0_um_per_V(self) -> float:
        """Static gain of the design model, um/V."""
        return self.model.static_gain_m_per_V * 1e6

    def canceller(self, amplifier: Amplifier | None = None) -> HysteresisCanceller:
        """A fresh hysteresis canceller on the design model's Everett table.

        ``amplifier``: the loop's amplifier, whose clipping and slew the canceller models so that its
        Preisach memory follows the voltage actually applied (None: an ideal amplifier).
        """
        return HysteresisCanceller(self.model.everett, self.model.deadband_V, self.model.memory_capacity,
                                   amplifier=amplifier)

    def controller(self, name: str, amplifier: Amplifier | None = None):
        """A fresh controller block of a registered kind (:func:`piezobench.testbench.kinds.block`)."""
        return kinds.block(name, self, amplifier)

    def closed_loop_poles(self, feedback: tuple | None = None, delay_samples: int = 0) -> np.ndarray:
        """Poles (z) of the sampled loop on the truth's linear part, the canceller taken as exact.

        Parameters
        ----------
        feedback : tuple (A, B, C, D) or None
            Discrete controller from the tracking error (um) to the voltage (V); None: no feedback (a
            feed-forward controller), the truth's own poles.
        delay_samples : int
            Computation delay: the command computed at sample k is applied from sample k + d.

        Returns
        -------
        numpy.ndarray
            The closed loop's eigenvalues.
        """
        Ad, Bd, Cd = self.truth_zoh
        if feedback is None:
            return np.linalg.eigvals(Ad)
        A, B, C, D = (np.atleast_2d(np.asarray(m, dtype=float)) for m in feedback)
        n, m, d = Ad.shape[0], A.shape[0], int(delay_samples)
        u_cmd = np.hstack([-(D @ Cd), C, np.zeros((1, d))])  # u_k = C xc_k + D (r_k - y_k), r = 0
        M = np.zeros((n + m + d, n + m + d))
        M[:n, :n] = Ad
        M[n:n + m, :n], M[n:n + m, n:n + m] = -B @ Cd, A
        if d == 0:
            M[:n] += Bd @ u_cmd
        else:  # a shift register of the d commands not yet applied, the oldest first
            M[:n, n + m] = Bd[:, 0]
            M[n + m:n + m + d - 1, n + m + 1:] = np.eye(d - 1)
            M[n + m + d - 1] = u_cmd[0]
        return np.linalg.eigvals(M)


def _module_files(name: str) -> list[Path]:
    """The files of a module (its source), or of a package (its ``.py``, ``.toml`` and ``.csv`` files)."""
    spec = importlib.util.find_spec(name)
    if spec.submodule_search_locations:
        return [path for folder in spec.submodule_search_locations for path in sorted(Path(folder).rglob("*"))
                if path.suffix in (".py", ".toml", ".csv") and "__pycache__" not in path.parts]
    return [Path(spec.origin)]


@lru_cache(maxsize=8)
def _sources_digest(modules: tuple[str, ...]) -> str:
    """SHA-256 of the modules' names and bytes."""
    digest = hashlib.sha256()
    for name in modules:
        for path in _module_files(name):
            digest.update(f"{name}:{path.name}".encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def _design_modules() -> tuple[str, ...]:
    """The modules the designs read: :data:`DESIGN_MODULES` and every designed kind's."""
    extra = [m for kind in kinds.kinds() if kind.design is not None for m in kind.design_modules]
    return tuple(dict.fromkeys((*DESIGN_MODULES, *extra)))


def _designed_options(options: tuple) -> tuple:
    """The options of the kinds that are designed (a feed-forward kind's options do not change a design)."""
    return tuple((name, value) for name, value in options
                 if kinds.get(name) is not None and kinds.get(name).design is not None)


def _user_files_digest(plant: PlantConfig) -> dict:
    """SHA-256 of each user file's bytes (beam, FORC, FMU), by path."""
    return {str(path): hashlib.sha256(path.read_bytes()).hexdigest() for path in plant.user_files()}


def design_key(plant: PlantConfig, fs_hz: float, options: tuple | None = None) -> str:
    """Cache key of the designs of ``plant`` at ``fs_hz`` with the kinds' ``options`` (default: theirs):
    configuration, rate, options, design code and user files."""
    options = kinds.default_options() if options is None else options
    key = {"format": _FORMAT, "plant": plant, "fs_hz": float(fs_hz), "options": _designed_options(options),
           "code": _sources_digest(_design_modules())}
    files = _user_files_digest(plant)
    if files:  # the shipped data are in the code digest; without user files the key is unchanged
        key["files"] = files
    return config_hash(key)


def compile_design(designs, key: str = "") -> CompiledDesign:
    """A :class:`~piezobench.testbench.design.DesignSet` as numbers (imports python-control: designing only)."""
    return CompiledDesign(key, designs.plant, designs.fs_hz, designs.truth, designs.model, dict(designs.feedback),
                          dict(designs.mismatch), designs.report(), designs.robustness_curves(), designs.truth_zoh())


def compiled_design(plant: PlantConfig, fs_hz: float = D.LOOP_RATE_HZ, options: tuple | None = None,
                    cache: bool = True) -> CompiledDesign:
    """The :class:`CompiledDesign` of a plant configuration, from the disk cache or designed now.

    Parameters
    ----------
    plant : PlantConfig
    fs_hz : float
        Loop rate, Hz.
    options : tuple of (str, options), optional
        The kinds' options (``Scenario.controller_options``); default: every kind's defaults.
    cache : bool
        Read and write ``<cache>/designs/<key>.pkl`` (:func:`piezobench.defaults.cache_dir`).
    """
    options = kinds.default_options() if options is None else tuple(options)
    key = design_key(plant, fs_hz, options)
    path = D.cache_dir() / "designs" / f"{key}.pkl"
    if cache and path.is_file():
        try:
            found = pickle.loads(path.read_bytes())
            if isinstance(found, CompiledDesign) and found.key == key:
                return found
        except Exception:  # noqa: BLE001 - a stale or damaged cache entry is redesigned, never trusted
            pass
    from piezobench.testbench.design import design_controllers  # the design stack, only when designing
    compiled = compile_design(design_controllers(plant, fs_hz, options), key)
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(path, pickle.dumps(compiled, protocol=pickle.HIGHEST_PROTOCOL))
    return compiled
