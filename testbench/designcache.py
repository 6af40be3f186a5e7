"""Designs as the loop needs them, cached on disk by configuration hash (as the plant FMU is).

A :class:`~piezobench.testbench.design.DesignSet` holds python-control objects; running a scenario needs
only numbers: each feedback controller's discrete matrices, the canceller's Everett table, the design
model's static gain, the truth plant (for its FMU), the design report and the robustness curves. A
:class:`CompiledDesign` holds exactly those, so a warm run loads it from
``<cache>/designs/<key>.pkl`` without importing python-control or designing anything.

The key hashes the plant configuration, the loop rate and the bytes of every source and data file the
design depends on (``models/``, ``testbench/`` design modules, and the user's beam, FORC and FMU files
of the configuration), so an edit of the code or of any data file redesigns. The cache is written atomically and a file that cannot be read is ignored and rewritten.
"""

from __future__ import annotations

import hashlib
import pickle
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from piezobench import defaults as D
from piezobench.atomic import write_bytes_atomic
from piezobench.models.plant import PlantSpec
from piezobench.testbench.blocks import Amplifier, DiscreteStateSpace
from piezobench.testbench.canonical import round_significant
from piezobench.testbench.config import PlantConfig, config_hash
from piezobench.testbench.controllers import FeedbackController, FeedforwardController, HysteresisCanceller

__all__ = ["CompiledDesign", "compiled_design", "design_key", "truth_fmu", "truth_plant_options"]

_FORMAT = 1
_PACKAGE = Path(__file__).resolve().parent.parent
#: Files whose content defines a design (hashed into the cache key).
_SOURCES = ("models", "testbench")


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
        ``{"hinf_cancel": (A, B, C, D), "pi_double_lead": (A, B, C, D)}``: discrete controllers from the
        tracking error (um) to V_hat or V (V), sample time ``1 / fs_hz``.
    mismatch : dict
        What the design model gets wrong about the truth.
    report : dict
        JSON-friendly design report (``DesignSet.report()``).
    robustness : tuple
        ``(freq_hz, {label: magnitude})``: the H-infinity loop's robustness curves (Fig 12).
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
        """A fresh controller block by its identifier (``testbench.controllers``)."""
        if name == "hinf_cancel":
            return FeedbackController(DiscreteStateSpace(*self.feedback[name]), self.canceller(amplifier))
        if name == "pi_double_lead":
            return FeedbackController(DiscreteStateSpace(*self.feedback[name]))
        if name == "open_loop":
            return FeedforwardController(self.g0_um_per_V)
        if name == "cancel_only":
            return FeedforwardController(self.g0_um_per_V, self.canceller(amplifier))
        raise ValueError(f"unknown controller {name!r}")

    def closed_loop_poles(self, feedback: tuple | None = None,
                          delay_samples: int = D.COMPUTATION_DELAY_SAMPLES) -> np.ndarray:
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
            The closed loop's eigenvalues, real and imaginary parts rounded to
            ``piezobench.defaults.CANONICAL_BITS`` (:func:`~piezobench.testbench.canonical.round_significant`):
            LAPACK's last bits differ between BLAS kernels, the verification windows built on them must not.
        """
        poles = self._poles(feedback, delay_samples)
        return round_significant(poles.real) + 1j * round_significant(poles.imag)

    def _poles(self, feedback: tuple | None, delay_samples: int) -> np.ndarray:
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


@lru_cache(maxsize=1)
def _sources_digest() -> str:
    digest = hashlib.sha256()
    for folder in _SOURCES:
        for path in sorted((_PACKAGE / folder).rglob("*")):
            if path.suffix in (".py", ".toml", ".csv") and "__pycache__" not in path.parts:
                digest.update(path.relative_to(_PACKAGE).as_posix().encode())
                digest.update(path.read_bytes())
    return digest.hexdigest()


def _user_files_digest(plant: PlantConfig) -> dict:
    """SHA-256 of each user file's bytes (beam, FORC, FMU), by path."""
    return {str(path): hashlib.sha256(path.read_bytes()).hexdigest() for path in plant.user_files()}


def design_key(plant: PlantConfig, fs_hz: float) -> str:
    """Cache key of the designs of ``plant`` at ``fs_hz``: configuration, rate, design code and user files."""
    key = {"format": _FORMAT, "plant": plant, "fs_hz": float(fs_hz), "code": _sources_digest()}
    files = _user_files_digest(plant)
    if files:  # the shipped data are in the code digest; without user files the key is unchanged
        key["files"] = files
    return config_hash(key)


def compiled_design(plant: PlantConfig, fs_hz: float = D.LOOP_RATE_HZ, cache: bool = True) -> CompiledDesign:
    """The :class:`CompiledDesign` of a plant configuration, from the disk cache or designed now.

    Parameters
    ----------
    plant : PlantConfig
    fs_hz : float
        Loop rate, Hz.
    cache : bool
        Read and write ``<cache>/designs/<key>.pkl`` (:func:`piezobench.defaults.cache_dir`).
    """
    key = design_key(plant, fs_hz)
    path = D.cache_dir() / "designs" / f"{key}.pkl"
    if cache and path.is_file():
        try:
            found = pickle.loads(path.read_bytes())
            if isinstance(found, CompiledDesign) and found.key == key:
                return found
        except Exception:  # noqa: BLE001 - a stale or damaged cache entry is redesigned, never trusted
            pass
    from piezobench.testbench.design import design_controllers  # the design stack, only when designing
    compiled = design_controllers(plant, fs_hz).compile(key)
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(path, pickle.dumps(compiled, protocol=pickle.HIGHEST_PROTOCOL))
    return compiled


def truth_plant_options(cfg: PlantConfig) -> dict:
    """``FmuPlant``'s keyword arguments for the truth's FMU: the project's, with its ``hysteresis``; or the
    user's (``[plant] fmu``), with its variable names, output unit and parameters and no ``hysteresis``."""
    if cfg.fmu is None:
        return {"hysteresis": cfg.hysteresis}
    return {"hysteresis": None, "input_name": cfg.input, "output_name": cfg.output, "output_unit": cfg.output_unit,
            "parameters": dict(cfg.parameters), "require_effective_input": False}


def truth_fmu(cfg: PlantConfig, truth: PlantSpec | None) -> Path:
    """The truth plant's FMU file: the user's (``[plant] fmu``), or the truth exported once per truth plant
    into the cache folder (``<cache>/<truth key>/BimorphPlant.fmu``)."""
    if cfg.fmu is not None:
        return Path(cfg.fmu)
    from piezobench.fmus.export import export_fmu
    return export_fmu(truth, D.cache_dir() / cfg.truth_key() / "BimorphPlant.fmu")
