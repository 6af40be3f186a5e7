"""Discrete blocks of the co-simulation loop: sensor, amplifier, linear controller.

The block protocol is deliberately small: ``reset()`` returns a block to its initial
state and ``step(value) -> value`` advances it by one sample of the loop (period ``dt_s``)
and returns its output. Every block here is single-input single-output and allocates
nothing per step (plain floats and preallocated arrays).
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from piezobench import defaults as D
from piezobench.testbench.canonical import modal_form

__all__ = ["NOISE_BLOCK_SAMPLES", "Block", "Sensor", "Amplifier", "DiscreteStateSpace"]

#: Noise samples the sensor draws at a time (2 MiB as a list of floats).
NOISE_BLOCK_SAMPLES = 65_536


class Block(Protocol):
    """One sample-rate block: ``reset()`` and ``step(value) -> value``."""

    def reset(self) -> None: ...

    def step(self, value: float) -> float: ...


class Sensor:
    """Tip-displacement sensor (the paper's laser sensor): bandwidth, noise, resolution.

    Parameters
    ----------
    dt_s : float
        Sample period, s.
    n_samples : int
        Length of the seeded noise sequence (the number of loop steps).
    noise_rms_um : float
        White measurement noise, um RMS.
    resolution_um : float
        Quantisation step of the reading, um (0: none).
    seed : int
        Seed of the noise sequence: the same seed gives the same run.
    bandwidth_hz : float or None
        First-order low-pass of the sensor, or None for ideal: f[k] = p f[k-1] + (1 - p) y[k]
        with p = exp(-2 pi f_c dt), i.e. pole and DC gain of the continuous filter, and the
        sample y[k] entering at once (no added sample of delay).

    Notes
    -----
    ``step`` takes the true tip displacement in metres and returns the reading in um:
    ``quantise(lowpass(y) + noise)``. The noise is drawn from one seeded generator
    (``numpy.random.default_rng(seed).normal``) in blocks of :data:`NOISE_BLOCK_SAMPLES`, as the
    steps use it: draws in blocks continue one sequence, so it is the same, bit for bit, as one
    draw of ``n_samples`` values, and memory stays bounded however long the run.
    """

    def __init__(self, dt_s: float, n_samples: int, noise_rms_um: float = D.SENSOR_NOISE_RMS_UM,
                 resolution_um: float = D.SENSOR_RESOLUTION_UM, seed: int = D.SENSOR_SEED,
                 bandwidth_hz: float | None = D.SENSOR_BANDWIDTH_HZ):
        if noise_rms_um < 0 or resolution_um < 0:
            raise ValueError("noise_rms_um and resolution_um must be >= 0")
        self.resolution_um = float(resolution_um)
        self.n_samples = int(n_samples)
        self._seed, self._noise_rms_um = seed, float(noise_rms_um)
        self._pole = math.exp(-2 * math.pi * bandwidth_hz * dt_s) if bandwidth_hz else 0.0
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self._seed)
        self._drawn = 0
        self._noise: list[float] = []  # the first block is drawn by the first step (a reset draws nothing)
        self._k = 0
        self._filtered = 0.0

    def _next_block(self) -> list[float]:
        """The next block of the noise sequence (IndexError once its ``n_samples`` values are used)."""
        size = min(NOISE_BLOCK_SAMPLES, self.n_samples - self._drawn)
        if size <= 0:
            raise IndexError(f"the sensor's noise sequence of {self.n_samples} samples is used up")
        self._drawn += size
        self._noise = self._rng.normal(0.0, self._noise_rms_um, size).tolist()
        return self._noise

    def step(self, y_m: float) -> float:
        pole, k = self._pole, self._k
        self._filtered = filtered = pole * self._filtered + (1.0 - pole) * y_m * 1e6
        try:
            noise = self._noise[k]
        except IndexError:  # no block yet, or it is used up (once per NOISE_BLOCK_SAMPLES steps): draw the next
            noise, k = self._next_block()[0], 0
        reading = filtered + noise
        self._k = k + 1
        q = self.resolution_um
        return round(reading / q) * q if q else reading


class Amplifier:
    """Power amplifier: voltage saturation and optional slew-rate limit.

    Parameters
    ----------
    dt_s : float
        Sample period, s.
    min_V, max_V : float
        Output range, V (default 0-60 V: the identified range and the paper's M_u).
    slew_V_per_s : float or None
        Largest |dV/dt|, V/s, or None for unlimited.

    Notes
    -----
    The output starts at ``min(max(0, min_V), max_V)``; each step clips the command to
    ``[min_V, max_V]``, then moves at most ``slew_V_per_s dt_s`` from the previous output.
    """

    def __init__(self, dt_s: float, min_V: float = D.AMPLIFIER_MIN_V, max_V: float = D.AMPLIFIER_MAX_V,
                 slew_V_per_s: float | None = D.AMPLIFIER_SLEW_V_PER_S):
        if not min_V < max_V:
            raise ValueError(f"amplifier needs min_V < max_V, got {min_V}, {max_V}")
        self.dt_s = float(dt_s)
        self.min_V, self.max_V = float(min_V), float(max_V)
        self.slew_V_per_s = slew_V_per_s
        self._max_dV = slew_V_per_s * dt_s if slew_V_per_s else math.inf
        self.reset()

    def reset(self) -> None:
        self._V = min(max(0.0, self.min_V), self.max_V)

    def copy(self) -> "Amplifier":
        """A fresh amplifier of the same limits and slew, reset (a model of this one that keeps its own state)."""
        return Amplifier(self.dt_s, self.min_V, self.max_V, self.slew_V_per_s)

    def step(self, V_cmd: float) -> float:
        # min(max(V_cmd, min_V), max_V) written out (builtin calls cost more than the
        # comparisons); the same result, NaN passing through included
        V = self.min_V if V_cmd < self.min_V else (self.max_V if V_cmd > self.max_V else V_cmd)
        if not self.slew_V_per_s:  # no slew limit: the clipped command is the output, whatever came before
            return V
        last, max_dV = self._V, self._max_dV
        dV = V - last
        if dV > max_dV:
            V = last + max_dV
        elif dV < -max_dV:
            V = last - max_dV
        self._V = V
        return V


class DiscreteStateSpace:
    """x[k+1] = A x[k] + B u[k],  y[k] = C x[k] + D u[k]  (SISO).

    The state is transformed to a block-diagonal (real modal) form when that is well
    conditioned, so that a step costs O(n) float operations rather than an O(n^2) matrix
    product; otherwise the dense form is stepped as it is. Either way the step is compiled
    once, when the block is made, into straight-line Python with every coefficient a
    literal (:attr:`step_source`): no loop, index or lookup per coefficient, which makes a
    step several times cheaper than a loop over the coefficients. The operations are those
    of the recursion written out, in its order: ``y = D u + sum_i C_i x_i`` and
    ``x_i <- sum_j A_ij x_j + B_i u``, summed left to right (the dense sums from 0.0, as the builtin
    ``sum`` of Python 3.11 adds), in modal form the 2x2 blocks (complex pairs) first, then the real
    poles. A block pickles and copies by being made again from its matrices, with its state.

    Parameters
    ----------
    A, B, C, D : array_like
        Discrete-time matrices, shapes (n, n), (n, 1), (1, n), (1, 1); finite.

    Attributes
    ----------
    n_states : int
    step : callable
        ``step(u) -> y``: y[k] for the input u[k], then the state advanced to x[k+1] (the compiled
        step, an attribute of each block, compiled when first used).
    step_source : str
        The Python source of ``step``, as compiled.
    """

    def __init__(self, A, B, C, D):
        A = np.atleast_2d(np.asarray(A, dtype=float))
        n = A.shape[0]
        B = np.asarray(B, dtype=float).reshape(n)
        C = np.asarray(C, dtype=float).reshape(n)
        D = float(np.asarray(D, dtype=float).reshape(-1)[0])
        if not (np.isfinite(A).all() and np.isfinite(B).all() and np.isfinite(C).all() and math.isfinite(D)):
            raise ValueError("DiscreteStateSpace needs finite matrices")
        self.D = D
        self.n_states = n
        self._matrices = (A, B, C, D)
        self._blocks = self._modal_blocks(A, B, C)
        if self._blocks is None:
            rows = [(A[i].tolist(), float(B[i])) for i in range(n)]
            self.step_source = _dense_step_source(rows, C.tolist(), D)
        else:  # the complex pairs' 2x2 blocks first, then the real poles
            ordered = [b for b in self._blocks if len(b) == 8] + [b for b in self._blocks if len(b) == 3]
            self.step_source = _modal_step_source(ordered, D)
        self._x = [0.0] * n

    def __getattr__(self, name: str):
        # ``step`` is compiled on first use (a block the native engine reads is never compiled: ~1-2 ms a run);
        # then it is an attribute of the instance and this is not called again
        if name != "step" or "_x" not in self.__dict__:
            raise AttributeError(name)
        namespace: dict = {}
        exec(compile(self.step_source, f"<DiscreteStateSpace step, n = {self.n_states}>", "exec"), namespace)
        self.step = namespace["make_step"](self._x)
        return self.step

    def __reduce__(self):
        # the compiled step is a closure, which does not pickle: a copy is made again, then given the state
        return _state_space_with_state, (*self._matrices, list(self._x))

    @staticmethod
    def _modal_blocks(A, B, C):
        """Real block-diagonal form [(a11, a12, a21, a22, b1, b2, c1, c2) or (a, b, c)], or None.

        A block-diagonal ``A`` (a canonical realisation, :mod:`piezobench.testbench.canonical`) is taken
        as it is; any other is transformed to the real modal form of :func:`~piezobench.testbench.
        canonical.modal_form` (unrounded), or None when its poles are repeated or nearly so (the
        transformation would be ill conditioned: the dense recursion is run instead).
        """
        if A.shape[0] == 0:
            return []
        given = _block_diagonal(A, B, C)
        if given is not None:
            return given
        modal = modal_form(A, B.reshape(-1, 1), C.reshape(1, -1))
        return None if modal is None else _block_diagonal(modal[0], modal[1].ravel(), modal[2].ravel())

    def reset(self) -> None:
        self._x[:] = [0.0] * self.n_states  # in place: the compiled step holds this list


def _block_diagonal(A, B, C) -> list[tuple] | None:
    """The blocks of an ``A`` that is exactly block diagonal in 1x1 and 2x2 blocks (complex pairs), else None.

    ``B`` and ``C`` are 1-D (n,)."""
    n, blocks, k = A.shape[0], [], 0
    while k < n:
        size = 2 if k + 1 < n and A[k + 1, k] != 0.0 else 1
        if size == 2 and (k + 2 < n and A[k + 2, k + 1] != 0.0):
            return None
        if np.any(A[k:k + size, :k] != 0.0) or np.any(A[k:k + size, k + size:] != 0.0):
            return None
        if size == 2:
            if A[k, k + 1] == 0.0:  # a coupled pair of real poles: transformed as any other matrix
                return None
            blocks.append((A[k, k], A[k, k + 1], A[k + 1, k], A[k + 1, k + 1], B[k], B[k + 1], C[k], C[k + 1]))
        else:
            blocks.append((A[k, k], B[k], C[k]))
        k += size
    return [tuple(float(v) for v in b) for b in blocks]


def _state_space_with_state(A, B, C, D, x: list) -> DiscreteStateSpace:
    """A :class:`DiscreteStateSpace` of these matrices in the state ``x`` (how a block is unpickled)."""
    block = DiscreteStateSpace(A, B, C, D)
    block._x[:] = x
    return block


#: Terms per statement of a compiled step: a longer sum is continued in the next statement, left to
#: right as before (``s = s + t17 + ...``), so that no expression nests deeper than this.
_TERMS_PER_STATEMENT = 16


def _sum_statements(target: str, terms: list[str], indent: str = "        ") -> list[str]:
    """``target = t1 + t2 + ...`` as statements of at most :data:`_TERMS_PER_STATEMENT` terms (left to right)."""
    lines, head = [], []
    for k in range(0, len(terms), _TERMS_PER_STATEMENT):
        lines.append(f"{indent}{target} = {' + '.join(head + terms[k:k + _TERMS_PER_STATEMENT])}")
        head = [target]
    return lines


def _step_source(n: int, output_terms: list[str], updates: list[tuple[str, list[str]]]) -> str:
    """``make_step(x)``: the step over the state list ``x``: the sums ``updates`` (the new state ``n_i``,
    from the old one ``x_i``), y, then the state stored."""
    state = ", ".join(f"x{i}" for i in range(n))
    lines = ["def make_step(x):", "    def step(u):"]
    if n:
        lines.append(f"        {state}{',' if n == 1 else ''} = x")
    for target, terms in updates:
        lines += _sum_statements(target, terms)
    lines += _sum_statements("y", output_terms)
    if n:
        lines.append(f"        x[:] = {', '.join(f'n{i}' for i in range(n))}{',' if n == 1 else ''}")
    lines += ["        return y", "    return step", ""]
    return "\n".join(lines)


def _dense_step_source(rows: list[tuple[list[float], float]], c: list[float], d: float) -> str:
    """Step source of the dense recursion: ``cx = 0.0 + C_0 x_0 + ...``, ``y = D u + cx``,
    ``n_i = 0.0 + A_i0 x_0 + ... + B_i u``: each sum from 0.0, left to right, as Python 3.11's builtin
    ``sum`` adds (on any Python: 3.12's ``sum`` compensates)."""
    def products(coefficients: list[float]) -> list[str]:
        return ["0.0"] + [f"{a!r} * x{j}" for j, a in enumerate(coefficients)]

    updates = [(f"n{i}", products(row) + [f"{b!r} * u"]) for i, (row, b) in enumerate(rows)]
    return _step_source(len(rows), [f"{d!r} * u", "cx"], [("cx", products(c))] + updates)


def _modal_step_source(blocks: list[tuple], d: float) -> str:
    """Step source of the modal recursion, block by block in the order given: a 2x2 block
    ``y += c1 x1 + c2 x2``, ``x <- A_b x + b u``; a real pole ``y += c x``, ``x <- a x + b u``."""
    output, updates, i = [f"{d!r} * u"], [], 0
    for b in blocks:
        if len(b) == 8:
            a11, a12, a21, a22, b1, b2, c1, c2 = b
            output.append(f"({c1!r} * x{i} + {c2!r} * x{i + 1})")
            updates += [(f"n{i}", [f"{a11!r} * x{i}", f"{a12!r} * x{i + 1}", f"{b1!r} * u"]),
                        (f"n{i + 1}", [f"{a21!r} * x{i}", f"{a22!r} * x{i + 1}", f"{b2!r} * u"])]
            i += 2
        else:
            a, bu, c = b
            output.append(f"{c!r} * x{i}")
            updates.append((f"n{i}", [f"{a!r} * x{i}", f"{bu!r} * u"]))
            i += 1
    return _step_source(i, output, updates)
