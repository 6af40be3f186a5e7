"""The plant: modal dynamics driven by the Preisach effective voltage (Eqs 23, 26).

``build_plant`` is the one call that turns the data files into everything the FMU and
the reference model need: FE model -> truncated modal model -> Everett table identified
from Table 2 through the same static gain. It is also how the testbench builds the
controllers' *design* model, with fewer modes and an Everett table identified from
other data (no inverse crime: see ``testbench`` and the scenario files).

Static correction. A truncated modal model misses the static flexibility of the
dropped modes (0.8 % with 4 modes, 3 % with 2, 11 % with 1: the piezo load is a tip moment; reported as ``dc_truncation_error``). The mode gains
are scaled by one common factor so the truncated model's DC gain equals the linear gain
the Everett table was identified with; quasi-static sweeps then reproduce Table 2.

Realistic physics, both off by default (the paper's plant): ``preisach_density = "smooth"``
replaces the Everett table by the smooth non-negative density of ``models.smooth_density``
(small-signal hysteresis), and ``creep_pct_per_decade > 0`` lets the actuation relax through the
spectrum of ``models.creep`` (creep, rate-dependent loops). The spec carries both tables
(``densities``): the FMU holds both and selects one with its ``preisach_density`` parameter.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from piezobench import defaults as D
from piezobench.models.bimorph import BimorphFE
from piezobench.models.creep import CreepSpectrum, creep_spectrum
from piezobench.models.identify import Identification, identify
from piezobench.models.modal import ModalPlant, modal_plant
from piezobench.models.preisach import EverettTable
from piezobench.models.smooth_density import fit_smooth_density
from piezobench.models.tables import BimorphSpec, ForcData, load_bimorph, load_forc

__all__ = ["PREISACH_DENSITIES", "PlantSpec", "build_plant"]

#: Preisach densities of the plant, in the order of the FMU's ``preisach_density`` values (0, 1).
PREISACH_DENSITIES = ("paper", "smooth")


@dataclass(frozen=True)
class PlantSpec:
    """Everything that defines the plant: what the FMU bakes in.

    Attributes
    ----------
    modal : ModalPlant
        Modal dynamics from V_eff (V) to tip displacement (m).
    everett : EverettTable
        Preisach operator V -> V_eff, volts.
    deadband_V : float
        Minor loops narrower than this are forgotten (bounded memory), volts.
    memory_capacity : int
        Maximum extrema on the Preisach memory stack.
    gain_reading : str
        "fe" or "measured" (``models.identify``).
    dc_truncation_error : float
        Share of the static FE gain the truncated modes miss, before the static correction
        (``models.modal.dc_gain_error``; positive: the truncation is too soft).
    identification : Identification
        The identification report (Eqs 22-23 on Table 2, the paper's density, whichever density
        the plant uses: it is what the designs' uncertainty bound is derived from).
    preisach_density : str
        "paper" or "smooth": which of ``densities`` is ``everett``.
    creep : CreepSpectrum
        The creep relaxations (``models.creep``; all weights zero when off).
    densities : dict of str to EverettTable
        The Everett table of every density of ``PREISACH_DENSITIES`` identified from the same data.
    """

    modal: ModalPlant
    everett: EverettTable
    deadband_V: float
    memory_capacity: int
    gain_reading: str
    dc_truncation_error: float
    identification: Identification
    preisach_density: str = D.PREISACH_DENSITY
    creep: CreepSpectrum = field(default_factory=lambda: creep_spectrum(0.0))
    densities: dict = field(default_factory=dict)

    @property
    def creep_pct_per_decade(self) -> float:
        """The creep coefficient, % per decade (0 = off)."""
        return self.creep.pct_per_decade

    @property
    def static_gain_m_per_V(self) -> float:
        return self.modal.static_gain_m_per_V


def build_plant(n_modes: int = D.PLANT_MODES, gain_reading: str = D.GAIN_READING, *, n_elements: int = D.FE_ELEMENTS,
                damping=None, frequencies_hz=None, static_gain_um_per_V=None,
                forc: ForcData | None = None, bimorph: BimorphSpec | None = None,
                ep_reading: str = D.EP_READING, negative_density: str = D.NEGATIVE_DENSITY,
                deadband_V: float = D.PREISACH_DEADBAND_V, memory_capacity: int = D.PREISACH_MEMORY_CAPACITY,
                preisach_density: str = D.PREISACH_DENSITY,
                creep_pct_per_decade: float = D.CREEP_PCT_PER_DECADE) -> PlantSpec:
    """Build the plant from the data files.

    Parameters
    ----------
    n_modes : int
        Bending modes kept (the FMU plant uses 4 by default, design models 1-2).
    gain_reading : {"measured", "fe"}
        Linear gain that carries V (``models.identify``); default "measured".
    n_elements : int
        FE elements.
    damping : sequence of float, optional
        Modal damping ratios (default ``models.modal``'s).
    frequencies_hz, static_gain_um_per_V : optional
        Calibrate the modal model to a measured beam (``ModalPlant.calibrated``); the
        static gain then also is the linear gain of the identification.
    forc : ForcData, optional
        FORC data (default Table 2); the design model passes perturbed or coarser data.
    bimorph : BimorphSpec, optional
        Geometry and materials (default Table 1).
    preisach_density : {"paper", "smooth"}
        The Everett table the plant uses: Eqs 8-9 on the data (default) or the smooth
        non-negative density fitted to them (``models.smooth_density``).
    creep_pct_per_decade : float
        Creep, % per decade of time after a step (``models.creep``); 0 = off (default).
    """
    if preisach_density not in PREISACH_DENSITIES:
        raise ValueError(f"preisach_density must be one of {PREISACH_DENSITIES}, got {preisach_density!r}")
    creep = creep_spectrum(creep_pct_per_decade)
    bimorph = bimorph or load_bimorph()
    forc = forc or load_forc()
    fe = BimorphFE(bimorph, n_elements=n_elements, ep_reading=ep_reading)
    fe_gain = fe.static_tip_per_volt()
    modal = modal_plant(fe, n_modes=n_modes, damping=damping)
    dc_error = 1.0 - modal.static_gain_m_per_V / fe_gain  # models.modal.dc_gain_error, without a second solve
    if static_gain_um_per_V is not None:
        ident = identify(forc, static_gain_um_per_V * 1e-6, "fe", negative_density)
        ident = Identification(ident.everett, ident.gain_m_per_V, "calibrated",
                               {**ident.report, "gain_reading": "calibrated", "fe_gain_um_per_V": fe_gain * 1e6})
    else:
        ident = identify(forc, fe_gain, gain_reading, negative_density)
    if frequencies_hz is not None or damping is not None:
        modal = modal.calibrated(frequencies_hz=frequencies_hz, damping=damping,
                                 static_gain_m_per_V=ident.gain_m_per_V)
    else:
        modal = modal.with_gain(ident.gain_m_per_V)
    densities = {"paper": ident.everett, "smooth": fit_smooth_density(forc, ident.gain_m_per_V).everett}
    return PlantSpec(modal, densities[preisach_density], deadband_V, memory_capacity, ident.gain_reading, dc_error,
                     ident, preisach_density, creep, densities)
