"""Designs as the loop needs them, cached on disk by configuration hash (as the plant FMU is).

A :class:`~piezobench.testbench.design.DesignSet` holds python-control objects; running a scenario needs
only numbers: each feedback controller's discrete matrices, the canceller's Everett table, the design
model's static gain, the design report and the robustness curves (the truth plant is the build stage's,
:mod:`piezobench.testbench.truth`). A :class:`CompiledDesign` holds exactly those, so a warm run loads it from
``<cache>/designs/<key>.pkl`` without importing python-control or designing anything.

The key hashes what the design reads: the plant configuration without the keys only the truth reads
(:data:`TRUTH_ONLY_KEYS`; all of it for a design model identified through the truth's FMU), the loop rate,
the options of every designed controller kind (:mod:`piezobench.testbench.kinds`) and the bytes of every
source and data file the design reads: the design-model modules (:data:`DESIGN_MODULES`, ``models/`` with
its data), each kind's ``design_modules``, and the user's beam, FORC and FMU files of the configuration. An
edit of that code or of any of those files redesigns; an edit of another module (the runner, the report) or
of a truth-only key (e.g. the truth's creep) does not. The cache is written atomically and a file that
cannot be read is ignored and rewritten (:func:`disk_cached`, which the truth analyses use too).

This module imports no design code: :func:`compiled_design` imports :mod:`piezobench.testbench.design`
(and python-control with it) only when it designs, so that a warm run loads its designs without it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import pickle
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

from piezobench import defaults as D
from piezobench.atomic import write_bytes_atomic
from piezobench.errors import SynthesisError
from piezobench.models.plant import PlantSpec
from piezobench.testbench import kinds
from piezobench.testbench.blocks import Amplifier
from piezobench.testbench.config import PlantConfig, config_hash
from piezobench.testbench.controllers import make_canceller

__all__ = ["DESIGN_MODULES", "TRUTH_ONLY_KEYS", "CompiledDesign", "cache_file", "compile_design", "compiled_design", "design_key",
           "design_view", "disk_cached", "sources_digest", "user_files_digest"]

_FORMAT = 3
#: ``[plant]`` keys that only the truth reads: its modes (the design model has its own), the hysteresis
#: switch, the creep and the Preisach density (the design model keeps the paper's).
TRUTH_ONLY_KEYS = ("modes", "hysteresis", "creep_pct_per_decade", "preisach_density")
#: The modules (dotted names; a package: all its files) a design model is built with: their bytes are hashed
#: into the cache key, with each designed kind's ``ControllerKind.design_modules``.
DESIGN_MODULES = ("piezobench.testbench.design", "piezobench.testbench.designcache", "piezobench.testbench.canonical",
                  "piezobench.testbench.config", "piezobench.testbench.controllers", "piezobench.testbench.blocks",
                  "piezobench.testbench.loopanalysis",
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
        The configuration designed for (the first one: scenarios whose plants differ only in
        :data:`TRUTH_ONLY_KEYS` share the design).
    fs_hz : float
        Loop rate, Hz.
    model : PlantSpec
        The design model (its Everett table drives the canceller).
    identified : PlantSpec or None
        With ``from = "identified"``: the identified plant with all its fitted modes (what stands in for
        the truth's linear model of a user FMU).
    feedback : dict
        ``{id: (A, B, C, D)}`` of every designed kind (:mod:`piezobench.testbench.kinds`): discrete
        controllers from the tracking error (um) to V_hat or V (V), sample time ``1 / fs_hz``.
    mismatch : dict
        What the design model gets wrong about the truth.
    report : dict
        JSON-friendly design report (``DesignSet.report()``).
    robustness : tuple
        ``(freq_hz, {label: magnitude})``: the robustness curves of report.md (the H-infinity loop's, Fig 12).
    undesignable : dict
        ``{id: (message, key)}``: the kinds that cannot be designed here (``DesignSet.undesignable``).
    """

    key: str
    plant: PlantConfig
    fs_hz: float
    model: PlantSpec
    identified: PlantSpec | None
    feedback: dict
    mismatch: dict
    report: dict
    robustness: tuple = field(repr=False)
    undesignable: dict = field(default_factory=dict)

    def require(self, names=None) -> None:
        """Raise the :class:`~piezobench.errors.SynthesisError` of the first kind of ``names`` (default: every
        kind) that could not be designed here (:attr:`undesignable`); nothing if all were."""
        for name in self.undesignable if names is None else names:
            if name in self.undesignable:
                raise SynthesisError(*self.undesignable[name])

    @property
    def g0_um_per_V(self) -> float:
        """Static gain of the design model, um/V."""
        return self.model.static_gain_m_per_V * 1e6

    def canceller(self, amplifier: Amplifier | None = None, kind: str = D.CANCELLER):
        """A fresh hysteresis canceller of ``kind`` (:data:`~piezobench.testbench.controllers.CANCELLERS`) on the
        design model (:func:`~piezobench.testbench.controllers.make_canceller`; None for "none").

        ``amplifier``: the loop's amplifier, whose clipping and slew the canceller models so that its
        memory follows the voltage actually applied (None: an ideal amplifier).
        """
        return make_canceller(kind, self.model, amplifier)

    def controller(self, name: str, amplifier: Amplifier | None = None, canceller: str | None = None):
        """A fresh controller block of a registered kind (:func:`piezobench.testbench.kinds.block`)."""
        return kinds.block(name, self, amplifier, canceller)


def _module_files(name: str) -> list[Path]:
    """The files of a module (its source), or of a package (its ``.py``, ``.toml`` and ``.csv`` files)."""
    spec = importlib.util.find_spec(name)
    if spec.submodule_search_locations:
        return [path for folder in spec.submodule_search_locations for path in sorted(Path(folder).rglob("*"))
                if path.suffix in (".py", ".toml", ".csv") and "__pycache__" not in path.parts]
    return [Path(spec.origin)]


@lru_cache(maxsize=8)
def sources_digest(modules: tuple[str, ...]) -> str:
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
    """The options of the kinds that are designed (a feed-forward kind's options do not change a design), those
    that do not change the design (``config_field(design=False)``: the canceller) at their defaults."""
    def design_only(value):
        loose = {f.name: f.default for f in dataclasses.fields(value) if not f.metadata.get("design", True)}
        return dataclasses.replace(value, **loose) if loose else value
    return tuple((name, design_only(value)) for name, value in options
                 if kinds.get(name) is not None and kinds.get(name).design is not None)


def user_files_digest(plant: PlantConfig) -> dict:
    """SHA-256 of each user file's bytes (beam, FORC, FMU), by path."""
    return {str(path): hashlib.sha256(path.read_bytes()).hexdigest() for path in plant.user_files()}


def design_view(plant: PlantConfig) -> dict:
    """What the design reads of a plant configuration: all of it but :data:`TRUTH_ONLY_KEYS` (all of it when
    the design model is identified through the truth's FMU, whose every key the experiments see)."""
    view = dataclasses.asdict(plant)
    if plant.design.model_from == "identified":
        return view
    return {key: value for key, value in view.items() if key not in TRUTH_ONLY_KEYS}


def design_key(plant: PlantConfig, fs_hz: float, options: tuple | None = None) -> str:
    """Cache key of the designs of ``plant`` at ``fs_hz`` with the kinds' ``options`` (default: every kind's;
    given: the default kinds' and the kinds of the entries, :func:`~piezobench.testbench.kinds.complete_options`):
    configuration, rate, options, design code and user files."""
    options = kinds.complete_options(options or (), ids=None if options is None else ())
    key = {"format": _FORMAT, "plant": design_view(plant), "fs_hz": float(fs_hz),
           "options": _designed_options(options), "code": sources_digest(_design_modules())}
    files = user_files_digest(plant)
    if files:  # the shipped data are in the code digest; without user files the key is unchanged
        key["files"] = files
    return config_hash(key)


def compile_design(designs, key: str = "") -> CompiledDesign:
    """A :class:`~piezobench.testbench.design.DesignSet` as numbers."""
    identified = designs.identification["model"] if designs.identification else None
    return CompiledDesign(key, designs.plant, designs.fs_hz, designs.model, identified, dict(designs.feedback),
                          dict(designs.mismatch), designs.report(), designs.robustness_curves(),
                          dict(designs.undesignable))


def compiled_design(plant: PlantConfig, fs_hz: float = D.LOOP_RATE_HZ, options: tuple | None = None,
                    cache: bool = True) -> CompiledDesign:
    """The :class:`CompiledDesign` of a plant configuration, from the disk cache or designed now.

    Parameters
    ----------
    plant : PlantConfig
    fs_hz : float
        Loop rate, Hz.
    options : tuple of (str, options), optional
        The options of the kinds to design (:func:`~piezobench.testbench.kinds.designed_options`), the
        default kinds' filled in; default: every kind, with its defaults.
    cache : bool
        Read and write ``<cache>/designs/<key>.pkl`` (:func:`piezobench.defaults.cache_dir`).
    """
    options = kinds.complete_options(options or (), ids=None if options is None else ())
    key = design_key(plant, fs_hz, options)

    def make() -> CompiledDesign:
        from piezobench.testbench.design import design_controllers  # the design stack, only when designing
        return compile_design(design_controllers(plant, fs_hz, options), key)

    return disk_cached("designs", key, CompiledDesign, make, cache)


def cache_file(folder: str, key: str) -> Path:
    """``<cache>/<folder>/<key>.pkl``: where :func:`disk_cached` keeps the entry of ``key``."""
    return D.cache_dir() / folder / f"{key}.pkl"


def disk_cached(folder: str, key: str, cls: type, make, cache: bool = True):
    """``<cache>/<folder>/<key>.pkl`` if it holds a ``cls`` with this ``key``, else ``make()``, written there.

    An entry that cannot be read, or is stale, is made again and rewritten (atomically), never trusted;
    ``cache=False`` neither reads nor writes.
    """
    path = cache_file(folder, key)
    if cache and path.is_file():
        try:
            found = pickle.loads(path.read_bytes())
            if isinstance(found, cls) and found.key == key:
                return found
        except Exception:  # noqa: BLE001 - a stale or damaged cache entry is made again, never trusted
            pass
    made = make()
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(path, pickle.dumps(made, protocol=pickle.HIGHEST_PROTOCOL))
    return made
