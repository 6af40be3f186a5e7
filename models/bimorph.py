"""Finite-element model of the clamped-free piezoelectric bimorph (Chao et al. 2011, section 4, Eqs 10-23).

The beam
--------
A core of thickness 2h (``spec.core_thickness_m``) spans ``0 <= x <= L``; over ``x1 <= x <= x2`` one piezo
layer of thickness h_p is bonded on each face. The mid-plane of the core is z = 0, so the upper layer spans
``h <= z <= h + h_p`` and the lower one ``-h - h_p <= z <= -h``. Displacements follow Eq 12:
``u_1(x, z) = u(x) - z w_x(x)``, ``u_3 = w(x)``, so the axial strain is ``eps = u_x - z w_xx`` (Eq 14).

Reading of the material data (Table 1 and Eq 10)
------------------------------------------------
Eq 10 is ``sigma = E_p eps - h31 D`` and ``E3 = -h31 eps + beta33 D + alphaP``. Voltage drive fixes the field
in each layer, ``E3 = V / h_p`` (parallel drive: middle electrode at V, both outer electrodes at 0, both layers
poled along +z, so E3 = +V/h_p in the upper and -V/h_p in the lower layer). Eliminating D gives

    sigma = c^E eps - e31 E3,    c^E = E_p - h31^2 / beta33,    e31 = h31 / beta33 = -15.08 C/m^2,

so the bending stiffness of a voltage-driven beam is the short-circuit one, c^E, and ``h31^2/beta33 =
7.09e9 N/m^2``. Table 1's 5.8e10 N/m^2 is read as c^E (``ep_reading="short_circuit"``, the default): then
``d31 = e31 / c^E = -260 pm/V``, a datasheet-like value for a soft PZT such as APC-856, and E_p of Eq 10 is
c^D = c^E + h31^2/beta33. ``ep_reading="open_circuit"`` instead puts 5.8e10 straight into Eq 10 as E_p = c^D,
so c^E = 5.8e10 - 7.09e9 N/m^2: the first frequency drops by about 5 % and the static gain rises by about 12 %.

Matrices (Eqs 20-21)
--------------------
Each node carries (u, w, w_x); u is linear and w Hermite-cubic in each element (Eq 20). With the section
properties about the mid-plane, ``EA = sum c_k A_k``, ``ES = sum c_k S_k``, ``EI = sum c_k I_k`` (S, I: first
and second moments of the layer areas about z = 0), the strain energy per length is
``1/2 [EA u_x^2 - 2 ES u_x w_xx + EI w_xx^2]`` (the general laminate; the symmetric bimorph has ES = 0, so
u decouples from w). The consistent mass carries the translational inertia ``rhoA (u_t^2 + w_t^2)`` of Eq 13
only (no rotary inertia): the model is pure Euler-Bernoulli, so it converges to the analytic
Euler-Bernoulli cantilever frequencies used as its reference. For this thin section the rotary inertia
would lower f1 by 5e-5 and f4 by 1.6e-3 (computed), far below the model's other uncertainties.

Electrical load (Eqs 21c, 23)
-----------------------------
A layer k with field ``s_k V / h_p`` adds the stress ``-e31 s_k V / h_p``; its virtual work over the layer is
``e31 s_k b V (delta u_x - z_ck delta w_xx)``, z_ck the layer centroid. Summed over the two layers
(s = +1 at z_c = +(h + h_p/2), s = -1 at z_c = -(h + h_p/2)) the axial forces cancel and the moment per volt
is ``M_V = 2 |e31| b z_c = 1.81e-4 N m/V`` (z_c = 0.30 mm), positive: a positive V bends the tip to +z
(the upper layer, with the field along its poling and d31 < 0, contracts). The load vector is
``c_F = int M_V N_w,xx dx`` over the patch (Eq 21c) and the FE input is the effective voltage of Eq 23,
``V_eff = V + 0.5 h_p alphaP(V)``: ``K Q = c_F V_eff``. (Eliminating D from Eq 10 as written would give
``V - h_p alphaP``; since alphaP is identified through this very gain from tip measurements, section 5, only
V_eff matters and Eq 23's convention is kept.)

Paper typos fixed here: Eq 17b's bending term must be the bending stiffness EI (with the piezo layers'
offset), not EA; Eq 21b's and 21c's lever arm (h + h_p) is replaced by the one that follows from the layer
geometry, z_c = h + h_p/2 for each layer (the two layers together: 2 z_c = 2h + h_p).

Boundary conditions (Eq 19): clamped at x = 0 (node-0 DOFs removed), free at x = L (natural conditions).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from piezobench import defaults as D

from . import exact
from .tables import BimorphSpec

DOFS_PER_NODE = 3  # (u, w, w_x)
# 4-point Gauss-Legendre rule, exact up to degree 7 (mass: 6), in closed form: correctly rounded square
# roots give the same bits on every machine (an eigenvalue solver's nodes differ in the last bit).
_INNER, _OUTER = math.sqrt(3 / 7 - 2 / 7 * math.sqrt(6 / 5)), math.sqrt(3 / 7 + 2 / 7 * math.sqrt(6 / 5))
_GAUSS_POINTS = np.array([-_OUTER, -_INNER, _INNER, _OUTER])
_GAUSS_WEIGHTS = np.array([18 - math.sqrt(30), 18 + math.sqrt(30), 18 + math.sqrt(30), 18 - math.sqrt(30)]) / 36


# --------------------------------------------------------------------------------------------------
# Material and section
# --------------------------------------------------------------------------------------------------


class PiezoConstants(NamedTuple):
    """Piezo constants under voltage drive (Eq 10 with D eliminated).

    Attributes
    ----------
    c_E_Pa : float
        Short-circuit modulus c^E (N/m^2), the stiffness of a voltage-driven layer.
    c_D_Pa : float
        Open-circuit modulus c^D = E_p of Eq 10 (N/m^2).
    e31_C_per_m2 : float
        Stress constant e31 = h31 / beta33 (C/m^2).
    """

    c_E_Pa: float
    c_D_Pa: float
    e31_C_per_m2: float


def piezo_constants(spec: BimorphSpec, ep_reading: str = D.EP_READING) -> PiezoConstants:
    """Moduli and stress constant of the piezo layers for one reading of Table 1.

    Parameters
    ----------
    spec : BimorphSpec
    ep_reading : {"short_circuit", "open_circuit"}
        Whether ``spec.piezo_youngs_modulus_Pa`` is c^E (default) or E_p = c^D of Eq 10.

    Returns
    -------
    PiezoConstants
    """
    coupling = spec.h31_N_per_C * spec.h31_N_per_C / spec.beta33_V_m_per_C  # c^D - c^E (Eq 10 with D eliminated)
    if ep_reading == "short_circuit":
        c_E = spec.piezo_youngs_modulus_Pa
    elif ep_reading == "open_circuit":
        c_E = spec.piezo_youngs_modulus_Pa - coupling
    else:
        raise ValueError(f"ep_reading must be 'short_circuit' or 'open_circuit', got {ep_reading!r}")
    if c_E <= 0:
        raise ValueError(f"the short-circuit modulus c^E = {c_E} Pa is not positive")
    return PiezoConstants(c_E, c_E + coupling, spec.h31_N_per_C / spec.beta33_V_m_per_C)


@dataclass(frozen=True)
class Layer:
    """One layer of the cross-section.

    Attributes
    ----------
    modulus_Pa : float
        Young's modulus (N/m^2); for a piezo layer the short-circuit c^E.
    density_kg_per_m3 : float
    z_bottom_m, z_top_m : float
        Layer faces, measured from the core mid-plane (m).
    width_m : float
    e31_C_per_m2 : float
        Stress constant (C/m^2); 0 for a passive layer.
    field_sign : int
        The field in the layer is ``field_sign * V / (z_top_m - z_bottom_m)`` along +z; 0 for a passive layer.
    """

    modulus_Pa: float
    density_kg_per_m3: float
    z_bottom_m: float
    z_top_m: float
    width_m: float
    e31_C_per_m2: float = 0.0
    field_sign: int = 0


@dataclass(frozen=True)
class Section:
    """Resultant properties of a laminated cross-section about the mid-plane z = 0.

    Attributes
    ----------
    EA : float
        Axial stiffness (N).
    ES : float
        Axial-bending coupling ``sum c_k S_k`` (N m); 0 for a symmetric section.
    EI : float
        Bending stiffness (N m^2).
    rhoA : float
        Mass per length (kg/m).
    N_per_V : float
        Axial force per volt of the piezo layers (N/V), conjugate to u_x.
    M_per_V : float
        Moment per volt (N m/V), conjugate to w_xx: the load is ``int (N_per_V u_x + M_per_V w_xx) dx``.
    """

    EA: float
    ES: float
    EI: float
    rhoA: float
    N_per_V: float
    M_per_V: float


def section_properties(layers: list[Layer]) -> Section:
    """Integrate the layers over the cross-section (moments about z = 0).

    Parameters
    ----------
    layers : list of Layer

    Returns
    -------
    Section
    """
    EA = ES = EI = rhoA = N_V = M_V = 0.0
    for layer in layers:
        z0, z1, b = layer.z_bottom_m, layer.z_top_m, layer.width_m
        area, first, second = b * (z1 - z0), b * (z1 * z1 - z0 * z0) / 2, b * (z1 * z1 * z1 - z0 * z0 * z0) / 3
        EA += layer.modulus_Pa * area
        ES += layer.modulus_Pa * first
        EI += layer.modulus_Pa * second
        rhoA += layer.density_kg_per_m3 * area
        # stress -e31 s V/t over the layer: virtual work e31 s b V (du_x - z_c dw_xx), z_c = first/area
        N_V += layer.e31_C_per_m2 * layer.field_sign * b
        M_V -= layer.e31_C_per_m2 * layer.field_sign * b * (first / area)
    return Section(EA, ES, EI, rhoA, N_V, M_V)


def bimorph_layers(spec: BimorphSpec, ep_reading: str = D.EP_READING) -> tuple[list[Layer], list[Layer]]:
    """Layers of the bare core and of the patched section.

    A bimorph (``spec.piezo_layers == 2``) has a piezo layer on each face, in parallel drive; a unimorph
    (1) has one piezo layer on the upper face, field ``+V / h_p``, and the core as its passive layer: the
    section is then asymmetric (ES != 0) and the FE couples u and w (:func:`section_properties`).

    Parameters
    ----------
    spec : BimorphSpec
    ep_reading : {"short_circuit", "open_circuit"}
        See :func:`piezo_constants`.

    Returns
    -------
    bare, patched : list of Layer
    """
    piezo = piezo_constants(spec, ep_reading)
    h, hp, b = spec.core_thickness_m / 2, spec.piezo_thickness_m, spec.width_m
    core = Layer(spec.core_youngs_modulus_Pa, spec.core_density_kg_per_m3, -h, h, b)
    upper = Layer(piezo.c_E_Pa, spec.piezo_density_kg_per_m3, h, h + hp, b, piezo.e31_C_per_m2, +1)
    if spec.piezo_layers == 1:
        return [core], [core, upper]
    lower = Layer(piezo.c_E_Pa, spec.piezo_density_kg_per_m3, -h - hp, -h, b, piezo.e31_C_per_m2, -1)
    return [core], [core, upper, lower]


# --------------------------------------------------------------------------------------------------
# Element (Eq 20)
# --------------------------------------------------------------------------------------------------


def shape_functions(xi: np.ndarray, length: float) -> tuple[np.ndarray, ...]:
    """Shape functions of the element with DOFs (u1, w1, w_x1, u2, w2, w_x2), Eq 20.

    Parameters
    ----------
    xi : ndarray, shape (q,)
        Local coordinates in [0, 1] (x = xi * length).
    length : float
        Element length s (m).

    Returns
    -------
    N_u, B_u, N_w, B_w : ndarray, shape (q, 6)
        u, u_x, w and w_xx at the points, per unit DOF.
    """
    s = length
    zero, one = np.zeros_like(xi), np.ones_like(xi)
    N_u = np.stack([1 - xi, zero, zero, xi, zero, zero], axis=1)
    B_u = np.stack([-one / s, zero, zero, one / s, zero, zero], axis=1)
    xi2, xi3 = xi * xi, xi * xi * xi  # products, not pow: the same bits with any SIMD pow
    N_w = np.stack([zero, 1 - 3 * xi2 + 2 * xi3, s * (xi - 2 * xi2 + xi3),
                    zero, 3 * xi2 - 2 * xi3, s * (-xi2 + xi3)], axis=1)
    B_w = np.stack([zero, (-6 + 12 * xi) / (s * s), (-4 + 6 * xi) / s,
                    zero, (6 - 12 * xi) / (s * s), (-2 + 6 * xi) / s], axis=1)
    return N_u, B_u, N_w, B_w


def element_matrices(section: Section, length: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Consistent mass, stiffness and load per volt of one element (Gauss quadrature, exact here).

    Parameters
    ----------
    section : Section
    length : float
        Element length (m).

    Returns
    -------
    M_e : ndarray, shape (6, 6)
        ``int rhoA (N_u^T N_u + N_w^T N_w) dx`` (kg; translational inertia only, Eq 13).
    K_e : ndarray, shape (6, 6)
        ``int [EA B_u^T B_u - ES (B_u^T B_w + B_w^T B_u) + EI B_w^T B_w] dx`` (Eq 15 with D eliminated).
    f_e : ndarray, shape (6,)
        ``int (N_per_V B_u + M_per_V B_w) dx`` per volt of V_eff (Eq 21c).
    """
    xi = (_GAUSS_POINTS + 1) / 2
    dx = _GAUSS_WEIGHTS * length / 2
    N_u, B_u, N_w, B_w = shape_functions(xi, length)

    def integral(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        # correctly rounded sums (math.fsum), not BLAS: the element matrices are the same bits everywhere
        return np.array([[math.fsum(dx[q] * a[q, i] * b[q, j] for q in range(dx.size)) for j in range(a.shape[1])]
                         for i in range(a.shape[1])])

    def gram(a: np.ndarray) -> np.ndarray:
        product = integral(a, a)
        return (product + product.T) / 2  # symmetric in exact arithmetic; made exact against round-off

    M_e = section.rhoA * (gram(N_u) + gram(N_w))
    coupling = integral(B_u, B_w)
    K_e = section.EA * gram(B_u) - section.ES * (coupling + coupling.T) + section.EI * gram(B_w)
    load = section.N_per_V * B_u + section.M_per_V * B_w
    f_e = np.array([math.fsum(dx[q] * load[q, i] for q in range(dx.size)) for i in range(load.shape[1])])
    return M_e, K_e, f_e


# --------------------------------------------------------------------------------------------------
# Mesh and assembly
# --------------------------------------------------------------------------------------------------


def mesh_nodes(length: float, n_elements: int, x1: float, x2: float) -> np.ndarray:
    """Node positions with nodes on the patch ends x1 and x2.

    The segments [0, x1], [x1, x2], [x2, L] of non-zero length get elements in proportion to their length
    (largest remainder, at least one each), uniformly spaced within each segment; a full patch gives the
    equally spaced mesh of the paper.

    Parameters
    ----------
    length : float
        Beam length L (m).
    n_elements : int
    x1, x2 : float
        Patch ends (m), ``0 <= x1 < x2 <= L``.

    Returns
    -------
    ndarray, shape (n_elements + 1,)
        Ascending node positions (m), with ``x1`` and ``x2`` among them.
    """
    if not 0.0 <= x1 < x2 <= length:
        raise ValueError(f"the patch [{x1}, {x2}] m must satisfy 0 <= x1 < x2 <= L = {length}")
    ends = sorted({0.0, x1, x2, length})
    segments = np.diff(ends)
    if n_elements < segments.size:
        raise ValueError(f"n_elements = {n_elements} cannot put nodes on 0, x1 = {x1}, x2 = {x2} and L = {length}: "
                         f"at least {segments.size} elements are needed")
    share = n_elements * segments / length
    counts = np.maximum(1, np.floor(share)).astype(int)
    while counts.sum() < n_elements:
        counts[np.argmax(share - counts)] += 1
    while counts.sum() > n_elements:
        shrinkable = np.where(counts > 1, share - counts, np.inf)
        counts[np.argmin(shrinkable)] -= 1
    pieces = [np.linspace(a, b, n + 1)[:-1] for a, b, n in zip(ends[:-1], ends[1:], counts)]
    return np.concatenate(pieces + [np.array([length])])


def assemble(nodes: np.ndarray, sections: list[Section]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Assemble the global matrices over all DOFs (u_i, w_i, w_x,i), node by node.

    Parameters
    ----------
    nodes : ndarray, shape (n + 1,)
        Node positions (m).
    sections : list of Section, length n
        Section of each element.

    Returns
    -------
    M, K : ndarray, shape (3 (n + 1), 3 (n + 1))
    f : ndarray, shape (3 (n + 1),)
        Load per volt of V_eff.
    """
    n_dof = DOFS_PER_NODE * nodes.size
    M, K, f = np.zeros((n_dof, n_dof)), np.zeros((n_dof, n_dof)), np.zeros(n_dof)
    for element, (section, length) in enumerate(zip(sections, np.diff(nodes))):
        M_e, K_e, f_e = element_matrices(section, length)
        dofs = np.arange(DOFS_PER_NODE * element, DOFS_PER_NODE * (element + 2))
        M[np.ix_(dofs, dofs)] += M_e
        K[np.ix_(dofs, dofs)] += K_e
        f[dofs] += f_e
    return M, K, f


# --------------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------------


class BimorphFE:
    """Clamped-free FE model of the bimorph, ``M Q'' + K Q = load_per_volt * V_eff`` (Eqs 21-23).

    Parameters
    ----------
    spec : BimorphSpec
    n_elements : int, optional
        Number of elements (default 16); nodes are placed on the patch ends (see :func:`mesh_nodes`).
    ep_reading : {"short_circuit", "open_circuit"}, optional
        How Table 1's piezo modulus is read (see the module docstring and :func:`piezo_constants`).

    Attributes
    ----------
    nodes_m : ndarray, shape (n_elements + 1,)
        Node positions (m).
    bare, patched : Section
        Sections outside and inside the patch.
    M, K : ndarray, shape (3 n_elements, 3 n_elements)
        Mass (kg) and stiffness matrices over the free DOFs (node 0 clamped, Eq 19). The free DOFs are
        ``(u_i, w_i, w_x,i)`` of nodes 1..n_elements, in that order.
    load_per_volt : ndarray, shape (3 n_elements,)
        c_F of Eq 23: generalised force per volt of ``V_eff = V + 0.5 h_p alphaP(V)``.
    tip_dof : int
        Index of w at x = L among the free DOFs.
    axial_dofs, bending_dofs : ndarray of int
        Indices of the u DOFs and of the (w, w_x) DOFs.
    """

    def __init__(self, spec: BimorphSpec, n_elements: int = D.FE_ELEMENTS, ep_reading: str = D.EP_READING):
        self.spec = spec
        self.ep_reading = ep_reading
        self.n_elements = int(n_elements)
        self.nodes_m = mesh_nodes(spec.length_m, self.n_elements, spec.x1_m, spec.x2_m)
        bare_layers, patched_layers = bimorph_layers(spec, ep_reading)
        self.bare, self.patched = section_properties(bare_layers), section_properties(patched_layers)
        centres = (self.nodes_m[:-1] + self.nodes_m[1:]) / 2
        in_patch = (centres > spec.x1_m) & (centres < spec.x2_m)
        M, K, f = assemble(self.nodes_m, [self.patched if inside else self.bare for inside in in_patch])
        free = slice(DOFS_PER_NODE, None)  # Eq 19: u = w = w_x = 0 at x = 0
        self.M, self.K, self.load_per_volt = M[free, free], K[free, free], f[free]
        self.tip_dof = DOFS_PER_NODE * self.n_elements - 2
        dofs = np.arange(self.M.shape[0])
        self.axial_dofs = dofs[dofs % DOFS_PER_NODE == 0]
        self.bending_dofs = dofs[dofs % DOFS_PER_NODE != 0]

    def static_tip_per_volt(self) -> float:
        """Static tip deflection per volt of V_eff, ``w(L) = [K^-1 c_F]_tip`` (Eq 22), m/V."""
        return float(exact.solve(self.K, self.load_per_volt)[self.tip_dof])  # the same bits on every machine

    def eigen(self, n: int | None = None, exact_modes=None) -> tuple[np.ndarray, np.ndarray]:
        """Lowest natural modes of ``K phi = omega^2 M phi``.

        LAPACK's ``eigh`` finds them; the modes in ``exact_modes`` (default: all returned) are then
        refined in decimal arithmetic (:func:`piezobench.models.exact.refine_eigenpair`): LAPACK's
        first bending frequency is off by ~1e-10 relative, differently on each BLAS kernel, the
        refined ones are the float64 nearest to the exact eigenpairs of ``(K, M)`` on every machine.

        Parameters
        ----------
        n : int, optional
            Number of modes (default: all ``3 n_elements``).
        exact_modes : sequence of int, optional
            Indices (into the n modes) to refine; ``()`` for LAPACK's alone.

        Returns
        -------
        omega : ndarray, shape (n,)
            Natural angular frequencies (rad/s), ascending.
        phi : ndarray, shape (3 n_elements, n)
            Mode shapes, mass-normalised (``phi.T @ M @ phi = I``), signed so that the tip deflection is
            positive (for modes without tip motion, the largest entry).
        """
        n_dof = self.M.shape[0]
        n = n_dof if n is None else int(n)
        if not 1 <= n <= n_dof:
            raise ValueError(f"n must be between 1 and {n_dof}, got {n}")
        import scipy.linalg  # only a modal solve needs scipy: a run from cached designs never imports it
        omega2, phi = scipy.linalg.eigh(self.K, self.M, subset_by_index=[0, n - 1])
        for i in (range(n) if exact_modes is None else exact_modes):
            omega2[i], phi[:, i] = exact.refine_eigenpair(self.K, self.M, omega2[i], phi[:, i])
        reference = np.where(np.abs(phi[self.tip_dof]) > 1e-9 * np.abs(phi).max(axis=0),
                             phi[self.tip_dof], phi[np.argmax(np.abs(phi), axis=0), np.arange(n)])
        return np.sqrt(omega2), phi * np.sign(reference)

    def natural_frequencies_hz(self, n: int | None = None) -> np.ndarray:
        """Lowest n natural frequencies (Hz), ascending; see :meth:`eigen`."""
        return self.eigen(n)[0] / (2 * np.pi)
