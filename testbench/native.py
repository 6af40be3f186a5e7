"""The native loop engine (``[loop] engine = "native"``): the whole closed loop in compiled code.

:class:`NativeLoop` has the interface of :class:`~piezobench.testbench.cosim.Loop` (``advance``, ``samples``,
``wall_s``, ``unbounded_at_s``) and takes the same blocks, but steps none of them in Python: it reads their
parameters, and ``fmus/src/native/loop.c`` runs the sensor, the controller (discrete state space, canceller,
feed-forward), the delay line, the amplifier and the plant, once per chunk of :data:`~.cosim.CHUNK_SAMPLES`
samples, through ctypes. The plant is the plant FMU's own C sources (its ``sources/``: FMI layer and model),
compiled with the loop into one shared library by the compiler and flags that built the FMU
(:mod:`piezobench.fmus.export`) and cached under ``<cache>/native/`` by the content hash of what went in.

What stays in Python: the reference (evaluated per chunk, as ``Loop`` does) and the sensor noise, drawn per
chunk from the sensor's seeded generator (``numpy.random.default_rng(seed).normal``: draws in pieces continue
one sequence, so they are the Python blocks' noise bit for bit). Every column is the Python engine's bit for
bit: the C code does the Python blocks' floating-point operations in their order (see loop.c).

:func:`why_not_native` says why a run cannot go native (a controller, sensor or amplifier that is not one of
the built-in blocks, a plant that is not piezobench's own FMU with its sources); :func:`make_loop` picks the
engine.
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from piezobench import defaults as D
from piezobench.errors import FmuError, UsageError
from piezobench.fmus import export
from piezobench.testbench.blocks import Amplifier, DiscreteStateSpace, Sensor
from piezobench.testbench.config import LOOP_ENGINES
from piezobench.testbench.controllers import FeedbackController, FeedforwardController, HysteresisCanceller
from piezobench.testbench.cosim import FmuPlant, Loop, advance_counts, delay_samples

__all__ = ["NativeLoop", "NativeUnavailable", "library", "make_loop", "why_not_native", "with_engine"]

LOOP_SOURCE = Path(export.SRC_DIR) / "native" / "loop.c"

_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")  # fmi2Status names, as cosim's
_NONFINITE, _FMU_ERROR = 2, 1  # loop.c's NATIVE_NONFINITE, NATIVE_FMU_ERROR


class NativeUnavailable(UsageError):
    """A run that cannot go native; the message says why (one line). Raised to the user (exit 2) only when
    "native" was demanded (``--engine native``)."""


# --------------------------------------------------------------------------------------------------
# The shared library
# --------------------------------------------------------------------------------------------------

_LIBRARIES: dict = {}  # by content key, and by (path, mtime, size) of the FMU files read
_LOCK = threading.Lock()


def _fmu_sources(fmu_path: Path) -> tuple[dict[str, bytes], list[str]]:
    """The files of the FMU's ``sources/`` and the C files the exporter compiles (``export.C_SOURCES``), or
    NativeUnavailable."""
    from fmpy import read_model_description
    md = read_model_description(str(fmu_path))
    if md.coSimulation is None or md.coSimulation.modelIdentifier != export.MODEL_IDENTIFIER:
        raise NativeUnavailable(f"the plant FMU {fmu_path.name} is not piezobench's {export.MODEL_IDENTIFIER}")
    with zipfile.ZipFile(fmu_path) as archive:
        files = {name[len("sources/"):]: archive.read(name) for name in archive.namelist()
                 if name.startswith("sources/") and not name.endswith("/")}
    c_files = list(export.C_SOURCES)
    missing = [c for c in c_files if c not in files]
    if missing or "model.c" not in files:
        raise NativeUnavailable(f"the plant FMU {fmu_path.name} carries no C sources ({missing or ['model.c']})")
    return files, c_files


def library(fmu_path) -> ctypes.CDLL:
    """The native loop compiled with this plant FMU's sources (built once, cached by content hash).

    Raises
    ------
    NativeUnavailable
        An FMU without sources, not piezobench's plant, or sources that do not compile.
    """
    stat = os.stat(fmu_path)
    seen = (os.fspath(fmu_path), stat.st_mtime_ns, stat.st_size)  # this file as last read: no second read
    if seen in _LIBRARIES:
        return _LIBRARIES[seen]
    fmu_path = Path(fmu_path)
    files, c_files = _fmu_sources(fmu_path)
    loop_c = LOOP_SOURCE.read_bytes()
    digest = hashlib.sha256(export.cflags_key() + b"\0" + loop_c)
    for name in sorted(files):
        digest.update(name.encode() + b"\0" + hashlib.sha256(files[name]).digest())
    key = digest.hexdigest()[:24]
    with _LOCK:
        if key in _LIBRARIES:
            _LIBRARIES[seen] = _LIBRARIES[key]
            return _LIBRARIES[key]
        target = D.cache_dir() / "native" / f"loop-{key}.so"
        try:
            if not target.is_file():
                _compile(files, c_files, loop_c, target)
            lib = ctypes.CDLL(str(target))
        except OSError as exc:  # an unwritable cache, a library that does not load
            raise NativeUnavailable(f"the native loop cannot be built or loaded at {target}: {exc}") from exc
        _declare(lib)
        _LIBRARIES[key] = _LIBRARIES[seen] = lib
        return lib


def _compile(files: dict[str, bytes], c_files: list[str], loop_c: bytes, target: Path) -> None:
    """Compile loop.c with the FMU's sources into ``target`` (written by rename: whole or not at all)."""
    try:
        cc = export._compiler()
    except export.FmuBuildError as exc:
        raise NativeUnavailable(str(exc)) from exc
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="native_", dir=target.parent) as tmp:
        src = Path(tmp) / "sources"
        src.mkdir()
        for name, content in files.items():
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            (src / name).write_bytes(content)
        (src / "native_loop.c").write_bytes(loop_c)
        lib = Path(tmp) / "loop.so"
        # -Bsymbolic: the loop's fmi2 calls bind to the FMU layer compiled in, never to another FMU's
        cmd = [cc, *export.CFLAGS, "-Wl,-Bsymbolic", "-I", str(src), "-o", str(lib), str(src / "native_loop.c"),
               *[str(src / c) for c in c_files], "-lm"]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        except OSError as exc:
            raise NativeUnavailable(f"could not run the C compiler {cc}: {exc}") from exc
        if proc.returncode != 0:
            first = (proc.stderr.strip().splitlines() or ["?"])[0]
            raise NativeUnavailable(f"the native loop does not compile with the plant's sources: {first}")
        os.replace(lib, target)


def _declare(lib: ctypes.CDLL) -> None:
    """The argument and result types of loop.c's three functions."""
    c_double_p, c_int_p, c_uint_p = (ctypes.POINTER(t) for t in (ctypes.c_double, ctypes.c_int, ctypes.c_uint))
    i, d, u, p = ctypes.c_int, ctypes.c_double, ctypes.c_uint, ctypes.c_void_p
    lib.native_loop_new.restype = p
    lib.native_loop_new.argtypes = [
        ctypes.c_char_p, ctypes.c_char_p, u, u, u, d, i, c_uint_p, c_int_p, c_double_p,  # plant
        d, d, c_double_p, i,  # sensor, amplifier, delay
        i, d, i, i, i, c_int_p, c_double_p, d,  # controller
        i, i, c_double_p, c_double_p, c_double_p, c_double_p, i, i, c_double_p]  # canceller
    lib.native_loop_free.restype = None
    lib.native_loop_free.argtypes = [p]
    lib.native_loop_run.restype = ctypes.c_long
    lib.native_loop_run.argtypes = [p, ctypes.c_long, ctypes.c_long, c_double_p, c_double_p, d, ctypes.c_long, d, d,
                                    *[c_double_p] * 6, c_int_p, c_int_p, ctypes.POINTER(ctypes.c_long), c_int_p]


# --------------------------------------------------------------------------------------------------
# What can go native
# --------------------------------------------------------------------------------------------------

def why_not_native(plant, controller, sensor, amplifier) -> str | None:
    """Why these blocks cannot run on the native engine (one line), or None if they can.

    ``plant`` is the :class:`~.cosim.FmuPlant`, or the path of its FMU (a check before any is loaded).

    Native runs the built-in blocks exactly as they are (:class:`~.blocks.Sensor`, :class:`~.blocks.Amplifier`,
    :class:`~.controllers.FeedbackController` on a :class:`~.blocks.DiscreteStateSpace`,
    :class:`~.controllers.FeedforwardController`, either behind a :class:`~.controllers.HysteresisCanceller`)
    and piezobench's own plant FMU with its sources; anything else (a user's Python block, a foreign FMU,
    ``models.reference``) runs on "python".
    """
    reason = _block_reason(plant, controller, sensor, amplifier)
    if reason is not None:
        return reason
    try:
        library(plant.path if isinstance(plant, FmuPlant) else plant)
    except NativeUnavailable as exc:
        return str(exc)
    return None


def _block_reason(plant, controller, sensor, amplifier) -> str | None:
    """:func:`why_not_native` without the plant FMU's sources: a block that is not a built-in one."""
    for block, kinds, what in ((controller, (FeedbackController, FeedforwardController), "controller"),
                               (sensor, (Sensor,), "sensor"), (amplifier, (Amplifier,), "amplifier"),
                               (plant, (FmuPlant,), "plant")):
        if type(block) not in kinds and not (what == "plant" and isinstance(block, (str, Path))):
            return f"the {what} is a {type(block).__name__}, not a built-in block"
    if isinstance(controller, FeedbackController) and type(controller.K) is not DiscreteStateSpace:
        return f"the controller's K is a {type(controller.K).__name__}, not a DiscreteStateSpace"
    canceller = controller.canceller
    if canceller is not None and type(canceller) is not HysteresisCanceller:
        return (f"the canceller is a {type(canceller).__name__}: the native engine ports only the Preisach "
                "canceller (HysteresisCanceller)")
    return None


def make_loop(engine: str, plant, controller, sensor, amplifier, dt_s: float, computation_delay_samples: int, *,
              demanded: bool = False, max_abs_y_um: float = math.inf, max_abs_V_eff_V: float = math.inf,
              notice=None):
    """The run's loop on ``engine``: a :class:`NativeLoop`, or a :class:`~.cosim.Loop` for "python".

    A run that cannot go native (:func:`why_not_native`) runs on "python" after ``notice`` (default: one
    line on stderr, once per reason and process) says why; with ``demanded`` it raises NativeUnavailable.
    """
    args = (plant, controller, sensor, amplifier, dt_s, computation_delay_samples)
    bounds = dict(max_abs_y_um=max_abs_y_um, max_abs_V_eff_V=max_abs_V_eff_V)
    if engine == "native":
        try:
            return NativeLoop(*args, **bounds)
        except NativeUnavailable as exc:
            reason = str(exc)
        if demanded:
            raise NativeUnavailable(f"engine native: {reason}")
        (notice or _notice_once)(f"engine native: {reason}; this run runs on python")
    return Loop(*args, **bounds)


_NOTICED: set[str] = set()


def _notice_once(message: str) -> None:
    if message not in _NOTICED:
        _NOTICED.add(message)
        print(message, file=sys.stderr)


# --------------------------------------------------------------------------------------------------
# The loop
# --------------------------------------------------------------------------------------------------

_DOUBLE_P = ctypes.POINTER(ctypes.c_double)


def _doubles(values) -> ctypes.Array:
    """A C array of doubles (at least one entry) for native_loop_new, which copies what it keeps."""
    values = np.ascontiguousarray(values, dtype=float).ravel()
    if values.size == 0:
        values = np.zeros(1)
    array = values.ctypes.data_as(_DOUBLE_P)
    array._keep = values  # the buffer lives as long as the pointer
    return array


def _amplifier_args(amplifier: Amplifier) -> ctypes.Array:
    """min_V, max_V, max_dV, the initial output, slew (1.0 / 0.0), as a fresh copy of ``amplifier`` has them."""
    amp = amplifier.copy()
    return _doubles([amp.min_V, amp.max_V, amp._max_dV if amp.slew_V_per_s else 0.0, amp._V,
                     1.0 if amp.slew_V_per_s else 0.0])


def _state_space_args(K: DiscreteStateSpace | None) -> tuple:
    """(n, modal, n_blocks, block sizes, coefficients, D) of K's compiled step (``blocks._modal_step_source``
    order: the complex pairs first, then the real poles; or the dense rows)."""
    if K is None:
        return 0, 1, 0, (ctypes.c_int * 1)(), _doubles([]), 0.0
    if K._blocks is None:
        A, B, C, _ = K._matrices
        return (K.n_states, 0, 0, (ctypes.c_int * 1)(), _doubles(np.concatenate([A.ravel(), B.ravel(), C.ravel()])),
                K.D)
    ordered = [b for b in K._blocks if len(b) == 8] + [b for b in K._blocks if len(b) == 3]
    sizes = [2 if len(b) == 8 else 1 for b in ordered]
    return (K.n_states, 1, len(ordered), (ctypes.c_int * max(1, len(sizes)))(*sizes),
            _doubles([c for b in ordered for c in b]), K.D)


def _parameters(plant: FmuPlant) -> tuple:
    """The plant's parameters in the order FmuPlant sets them: (count, vr, type, value); type 0 Real,
    1 Integer, 2 Boolean."""
    entries = []
    if plant.hysteresis is not None:
        entries.append((plant._vr["hysteresis"], 2, 1.0 if plant.hysteresis else 0.0))
    unknown = sorted(set(plant.parameters) - set(plant._vr))
    if unknown:
        raise FmuError(f"{plant.path}: the FMU has no parameter {unknown[0]!r}")
    for name, value in plant.parameters.items():
        kind = {"Boolean": 2, "Integer": 1}.get(plant._variables[name].type, 0)
        entries.append((plant._vr[name], kind, float(value)))
    n = len(entries)
    return (n, (ctypes.c_uint * max(1, n))(*[e[0] for e in entries]), (ctypes.c_int * max(1, n))(*[e[1] for e in entries]),
            _doubles([e[2] for e in entries]))


class NativeLoop:
    """The fixed-rate loop of one run in compiled code: :class:`~.cosim.Loop`'s interface and numbers.

    Parameters
    ----------
    plant, controller, sensor, amplifier, dt_s, computation_delay_samples, max_abs_y_um, max_abs_V_eff_V
        As :class:`~.cosim.Loop`; the blocks must pass :func:`why_not_native`. They are read, not stepped
        (their own states do not change); the loop starts from their reset state.

    Attributes
    ----------
    samples : int
    wall_s : float
        Wall time of the loop alone so far (the compiled calls and the noise draws), s.
    unbounded_at_s : float or None
    """

    def __init__(self, plant, controller, sensor, amplifier, dt_s: float,
                 computation_delay_samples: int = D.COMPUTATION_DELAY_SAMPLES, *,
                 max_abs_y_um: float = math.inf, max_abs_V_eff_V: float = math.inf):
        d = delay_samples(computation_delay_samples)
        reason = _block_reason(plant, controller, sensor, amplifier)
        if reason is not None:
            raise NativeUnavailable(reason)
        self._lib = lib = library(plant.path)  # NativeUnavailable for an FMU without sources
        self.dt_s, self.delay = float(dt_s), d
        self._bound_m, self._bound_V = max_abs_y_um * 1e-6, float(max_abs_V_eff_V)
        self._sensor, self._noise_rms_um = sensor, sensor._noise_rms_um
        self._rng = np.random.default_rng(sensor._seed)  # Sensor.reset's generator: the same noise sequence
        self._with_v_hat = hasattr(controller, "V_hat_V")
        self._path = plant.path
        canceller = controller.canceller
        feedback = isinstance(controller, FeedbackController)
        n, modal, n_blocks, sizes, coef, D_ = _state_space_args(controller.K if feedback else None)
        if canceller is not None:
            op = canceller.model
            ev = op.everett
            m = len(ev._nodes)
            ev_args = (m, _doubles(ev.nodes_V), _doubles(ev.values_V), _doubles(ev._inv_width),
                       _doubles([ev.input_min_V, ev.input_max_V, op.deadband_V]), op.memory_capacity)
            amp = canceller.amplifier
            amp_args = (0, _doubles([])) if amp is None else (1, _amplifier_args(amp))
        else:
            ev_args = (0, _doubles([]), _doubles([]), _doubles([]), _doubles([0, 0, 0]), 0)
            amp_args = (0, _doubles([]))
        inv_gain = 0.0 if feedback else controller._inv_gain
        n_par, par_vr, par_type, par_value = _parameters(plant)
        resources = Path(os.path.abspath(os.path.join(plant._unzipdir, "resources"))).as_uri().encode()
        self._ctx = lib.native_loop_new(
            plant._fmu.guid.encode(), resources, plant._vr_in[0], plant._vr_out[0], plant._vr_out[1],
            plant._output_scale, n_par, par_vr, par_type, par_value,
            sensor._pole, sensor.resolution_um, _amplifier_args(amplifier), d,
            1 if feedback else 0, inv_gain, n, modal, n_blocks, sizes, coef, D_,
            1 if canceller is not None else 0, *ev_args, *amp_args)
        if not self._ctx:
            raise FmuError(f"{plant.path}: the native loop could not instantiate and initialise the FMU")
        self.samples, self.wall_s, self.unbounded_at_s = 0, 0.0, None

    def close(self) -> None:
        """Free the compiled loop's plant instance and blocks (idempotent)."""
        ctx, self._ctx = getattr(self, "_ctx", None), None
        if ctx:
            self._lib.native_loop_free(ctx)

    def __del__(self):
        self.close()

    def advance(self, reference_um, n_samples: int, sink, chunk_samples: int | None = None) -> None:
        """As :meth:`.cosim.Loop.advance`: the next ``n_samples`` samples, handed to ``sink`` chunk by chunk."""
        n, chunk = advance_counts(self.samples, n_samples, chunk_samples, self._sensor)
        if self.unbounded_at_s is not None:
            return
        pointer = ctypes.POINTER(ctypes.c_double)
        unbounded, status, fmi_status, where = ctypes.c_int(), ctypes.c_int(), ctypes.c_int(), ctypes.c_long()
        start = self.samples
        for c0 in range(0, n, chunk):
            k0 = start + c0
            t = np.arange(k0, k0 + min(chunk, n - c0)) * self.dt_s
            r_array = (np.array(reference_um(t), dtype=float) if callable(reference_um)
                       else np.array(reference_um[c0:c0 + t.size], dtype=float))
            m = r_array.size
            t0 = time.perf_counter()
            noise = self._rng.normal(0.0, self._noise_rms_um, m)
            columns = np.empty((6, m))
            y_m, y_meas, v_hat, v_cmd, v_out, v_eff = columns
            ran = self._lib.native_loop_run(
                self._ctx, k0, m, r_array.ctypes.data_as(pointer), noise.ctypes.data_as(pointer), self.dt_s,
                D.BOUND_CHECK_SAMPLES, self._bound_m, self._bound_V,
                *[col.ctypes.data_as(pointer) for col in columns], ctypes.byref(unbounded), ctypes.byref(status),
                ctypes.byref(where), ctypes.byref(fmi_status))
            self.wall_s += time.perf_counter() - t0
            if status.value == _FMU_ERROR:
                k = where.value
                raise FmuError(f"{self._path.name}: fmi2{_STATUS[fmi_status.value]} at t = {k * self.dt_s:.6g} s "
                               f"(V = {float(v_out[k - k0])!r}, h = {self.dt_s!r})")
            if status.value == _NONFINITE:
                raise ValueError(f"inverse target must be finite, got {float(v_hat[where.value - k0])!r}")
            if unbounded.value:
                self.unbounded_at_s = (k0 + ran) * self.dt_s
            self.samples += ran
            V_cmd = v_cmd[:ran]
            sink({"t_s": t[:ran], "r_um": r_array[:ran], "y_um": y_m[:ran] * 1e6, "y_meas_um": y_meas[:ran],
                  "V_hat_V": v_hat[:ran] if self._with_v_hat else V_cmd, "V_cmd_V": V_cmd, "V_V": v_out[:ran],
                  "V_eff_V": v_eff[:ran]})
            if self.unbounded_at_s is not None:
                return


def with_engine(scenarios: list, engine: str | None) -> list:
    """The scenarios (:class:`~piezobench.testbench.config.Scenario`) with ``[loop] engine`` replaced by ``engine``
    (None: as they are)."""
    if engine is None:
        return scenarios
    if engine not in LOOP_ENGINES:
        raise UsageError(f"--engine: found {engine!r}, expected one of {', '.join(LOOP_ENGINES)}")
    return [replace(sc, loop=replace(sc.loop, engine=engine)) for sc in scenarios]
