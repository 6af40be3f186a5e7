"""The co-simulation master: a fixed-rate loop around the plant FMU.

Each loop sample k (period ``dt_s``, 20 kHz by default) does, in this order:

1. the sensor reads the tip displacement y(t_k) (noise, resolution, bandwidth);
2. the controller computes V_cmd from r(t_k) and the reading;
3. the amplifier saturates and slew-limits the command computed ``computation_delay_samples`` samples
   earlier (default 0: this sample's) to V;
4. the plant FMU holds V over [t_k, t_k + dt_s] (``fmi2DoStep``) and returns y(t_k+1).

The plant is reached only through ``FmuPlant``, which calls the FMU's ``fmi2SetReal``,
``fmi2DoStep`` and ``fmi2GetReal`` directly through fmpy's loaded library with ctypes
arrays made once: nothing is allocated per step beyond Python floats. Any object with
``reset()`` and ``do_step(V, h) -> (tip_m, V_eff)`` can stand in for the FMU, which is how
the tests compare the loop on the FMU with the same loop on ``models.reference``.

``FmuPlant`` steps any FMI 2.0 Co-Simulation FMU the same way: the project's own (input ``V``,
outputs ``tip_displacement`` in m and ``V_eff``) or one the user brings, with its own input and
output names, an output in m or um and parameter start values. :func:`check_fmu` checks such an
FMU's interface (causality, type, unit) before anything runs.
"""

from __future__ import annotations

import collections
import ctypes
import math
import operator
import shutil
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from piezobench import defaults as D
from piezobench.errors import FmuError, one_line
from piezobench.files import process_alive
from piezobench.testbench.config import OUTPUT_UNITS

__all__ = ["CHUNK_SAMPLES", "FmuPlant", "FmuError", "FmuInterface", "FmuMismatch", "check_fmu", "run_loop",
           "Loop", "loop_frame", "LOOP_COLUMNS"]

LOOP_COLUMNS = ("t_s", "r_um", "y_um", "y_meas_um", "V_hat_V", "V_cmd_V", "V_V", "V_eff_V")

_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")


class FmuMismatch(FmuError):
    """A user FMU whose interface does not fit its ``[plant]`` keys.

    Parameters
    ----------
    key : str
        The ``[plant]`` key it concerns (``fmu``, ``input``, ``output``, ``output_unit``, ``parameters.NAME``).
    found, expected : str
        What the FMU has, and what the key asks for.
    """

    def __init__(self, path, key: str, found: str, expected: str) -> None:
        self.key, self.found, self.expected = key, found, expected
        super().__init__(f"{path}: {key}: found {found}, expected {expected}")


@dataclass(frozen=True)
class FmuInterface:
    """What :func:`check_fmu` found: the FMU's input range and whether it has a ``V_eff`` output.

    Attributes
    ----------
    input_min_V, input_max_V : float or None
        The ``min`` / ``max`` the FMU declares for its input, V (None if it declares none).
    has_effective_input : bool
        Whether a Real output ``V_eff`` exists (the project's FMU: the Preisach effective voltage).
    """

    input_min_V: float | None
    input_max_V: float | None
    has_effective_input: bool


_VOLT_BASE = {"kg": 1, "m": 2, "s": -3, "A": -1}
_METRE_BASE = {"m": 1}


def _unit_is(md, unit_name: str | None, wanted: str, base: dict, factor: float) -> bool:
    """Whether a declared unit is ``wanted``: by name, or by its SI base units and factor."""
    if unit_name == wanted:
        return True
    unit = next((u for u in md.unitDefinitions if u.name == unit_name), None)
    bu = getattr(unit, "baseUnit", None)
    if bu is None:
        return False
    exponents = {k: getattr(bu, k, 0) or 0 for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad")}
    return all(exponents[k] == base.get(k, 0) for k in exponents) and math.isclose(
        (bu.factor or 1.0), factor, rel_tol=1e-12) and not (bu.offset or 0.0)


def check_fmu(path, input_name: str = "V", output_name: str = "tip_displacement", output_unit: str = "m",
              parameters: dict | None = None) -> FmuInterface:
    """Check that an FMU can be stepped as the testbench's plant, without running it.

    Checked: a readable FMI 2.0 Co-Simulation FMU with a binary for this platform; ``input_name`` a Real
    variable of causality ``input``, unit V if it declares one; ``output_name`` a Real ``output``, unit
    ``output_unit`` (m or um) if it declares one; each parameter a ``parameter`` (fixed or tunable) whose
    type fits its value (a boolean for a Boolean, an integer for an Integer, a number for a Real).

    Parameters
    ----------
    path : str or Path
        The .fmu file.
    input_name, output_name : str
        Variable names of the drive voltage and the tip displacement.
    output_unit : {"m", "um"}
        Unit of the output.
    parameters : dict, optional
        Parameter start values by name.

    Returns
    -------
    FmuInterface

    Raises
    ------
    FmuMismatch
        Naming the ``[plant]`` key concerned (``fmu`` for the file itself).
    """
    return _checked_model_description(path, input_name, output_name, output_unit, parameters)[0]


def _checked_model_description(path, input_name: str, output_name: str, output_unit: str,
                               parameters: dict | None) -> tuple:
    """:func:`check_fmu`'s checks: ``(FmuInterface, the model description read)``."""
    from fmpy import platform
    path = Path(path)
    try:
        md = read_model_description(str(path))
    except Exception as exc:  # noqa: BLE001 - fmpy raises bare exceptions for invalid XML
        raise FmuMismatch(path, "fmu", f"a file that is not a readable FMU ({one_line(exc)})",
                          "an FMI 2.0 Co-Simulation .fmu") from exc
    if md.fmiVersion != "2.0":
        raise FmuMismatch(path, "fmu", f"an FMI {md.fmiVersion} FMU", "FMI 2.0")
    if md.coSimulation is None:
        raise FmuMismatch(path, "fmu", "a Model-Exchange-only FMU", "an FMI 2.0 Co-Simulation FMU")
    ident = md.coSimulation.modelIdentifier
    suffix = {"win32": ".dll", "win64": ".dll", "darwin64": ".dylib"}.get(platform, ".so")
    with zipfile.ZipFile(path) as archive:
        if f"binaries/{platform}/{ident}{suffix}" not in archive.namelist():
            raise FmuMismatch(path, "fmu", f"no binary binaries/{platform}/{ident}{suffix}",
                              f"an FMU compiled for this platform ({platform})")
    variables = {v.name: v for v in md.modelVariables}

    def variable(key: str, name: str, causality: str):
        v = variables.get(name)
        if v is None:
            close = [n for n in variables if variables[n].causality == causality]
            raise FmuMismatch(path, key, f"no variable {name!r}", f"a {causality} of the FMU: one of {close}")
        if v.causality != causality or v.type != "Real":
            raise FmuMismatch(path, key, f"{name!r} of causality {v.causality} and type {v.type}",
                              f"a Real variable of causality {causality}")
        return v

    v_in = variable("input", input_name, "input")
    if v_in.unit is not None and not _unit_is(md, v_in.unit, "V", _VOLT_BASE, 1.0):
        raise FmuMismatch(path, "input", f"{input_name!r} in {v_in.unit!r}", "an input in V")
    v_out = variable("output", output_name, "output")
    factor = OUTPUT_UNITS[output_unit]
    if v_out.unit is not None and not _unit_is(md, v_out.unit, output_unit, _METRE_BASE, factor):
        raise FmuMismatch(path, "output_unit", f"{output_name!r} in {v_out.unit!r}",
                          f"the unit output_unit = {output_unit!r} says (m or um)")
    for name, value in (parameters or {}).items():
        v = variables.get(name)
        key = f"parameters.{name}"
        if v is None or v.causality != "parameter" or v.variability not in ("fixed", "tunable"):
            found = "no such variable" if v is None else f"a variable of causality {v.causality}"
            raise FmuMismatch(path, key, found, "a parameter of the FMU (causality parameter, fixed or tunable)")
        fits = {"Boolean": isinstance(value, bool), "Integer": isinstance(value, int) and not isinstance(value, bool),
                "Real": isinstance(value, (int, float)) and not isinstance(value, bool)}.get(v.type, False)
        if not fits:
            raise FmuMismatch(path, key, f"{value!r} for a {v.type} parameter", f"a value of type {v.type}")
    effective = variables.get("V_eff")
    return FmuInterface(None if v_in.min is None else float(v_in.min), None if v_in.max is None else float(v_in.max),
                        effective is not None and effective.type == "Real" and effective.causality == "output"), md


def _extraction_dir() -> str:
    """A new folder for an extracted FMU, ``<cache>/extracted/<pid>-<random>``; folders of processes that no
    longer exist (a run killed before it could clean up) are removed first."""
    import os
    import tempfile
    base = D.cache_dir() / "extracted"
    base.mkdir(parents=True, exist_ok=True)
    for folder in base.iterdir():
        pid = folder.name.split("-", 1)[0]
        if folder.is_dir() and not folder.is_symlink() and pid.isdigit() and not process_alive(int(pid)):
            shutil.rmtree(folder, ignore_errors=True)
    return tempfile.mkdtemp(prefix=f"{os.getpid()}-", dir=base)


class FmuPlant:
    """A plant FMU, loaded with fmpy and stepped through raw FMI 2.0 calls.

    Parameters
    ----------
    fmu_path : str or Path
        The project's BimorphPlant.fmu (``fmus.export.export_fmu``) or any FMI 2.0 Co-Simulation FMU
        that passes :func:`check_fmu`.
    hysteresis : bool or None
        Value of the FMU's ``hysteresis`` parameter; None: not set (an FMU without one).
    instance_name : str
        FMI instance name (several instances may live in one process).
    input_name, output_name : str
        The drive voltage input (V) and the tip displacement output.
    output_unit : {"m", "um"}
        Unit of that output; ``do_step`` returns metres.
    parameters : mapping of str to value, optional
        Parameter start values set before each initialisation: the user's (e.g. ``{zeta = 0.02}``) or a
        sweep's (``frequency_1``, ``gain_scale``, ...); the others keep their start values.
        :attr:`parameters` may be replaced between runs: :meth:`reset` applies it.
    require_effective_input : bool
        Require the project's ``V_eff`` output (default); False: read it if the FMU has one, else
        ``do_step`` returns NaN in its place.
    """

    def __init__(self, fmu_path, hysteresis: bool | None = True, instance_name: str = "plant", *,
                 input_name: str = "V", output_name: str = "tip_displacement", output_unit: str = "m",
                 parameters: dict | None = None, require_effective_input: bool = True):
        self.path = Path(fmu_path)
        self.parameters = dict(parameters or {})
        self._fmu = None
        interface, md = _checked_model_description(self.path, input_name, output_name, output_unit, parameters)
        self._variables = {v.name: v for v in md.modelVariables}
        self._vr = {v.name: v.valueReference for v in md.modelVariables}
        if hysteresis is not None and "hysteresis" not in self._vr:
            raise FmuError(f"{self.path}: the FMU has no variable 'hysteresis'")
        self._output_scale = OUTPUT_UNITS[output_unit]
        self._has_effective_input = interface.has_effective_input
        if require_effective_input and not self._has_effective_input:
            raise FmuError(f"{self.path}: the FMU has no variable 'V_eff'")
        self._unzipdir = extract(str(self.path), unzipdir=_extraction_dir())
        try:
            fmu = FMU2Slave(guid=md.guid, unzipDirectory=self._unzipdir,
                            modelIdentifier=md.coSimulation.modelIdentifier, instanceName=instance_name)
            fmu.instantiate(loggingOn=False)
        except Exception as exc:  # fmpy raises a bare Exception when fmi2Instantiate returns NULL
            shutil.rmtree(self._unzipdir, ignore_errors=True)
            raise FmuError(f"{self.path}: cannot instantiate the FMU ({exc})") from exc
        self._fmu = fmu
        self.hysteresis = hysteresis
        # The loop's own handles on fmi2SetReal/DoStep/GetReal, without fmpy's argtypes:
        # with argtypes ctypes converts all four arguments through from_param on every call
        # (half the cost of the three calls). These take arguments already of the C types
        # (c_void_p, arrays passed as pointers, c_size_t, c_double; fmi2Boolean is a C int)
        # and return the fmi2Status (c_int).
        dll = self._fmu.dll
        status_function = ctypes.CFUNCTYPE(ctypes.c_int)
        self._set_real, self._do_step, self._get_real = (
            status_function((name, dll)) for name in ("fmi2SetReal", "fmi2DoStep", "fmi2GetReal"))
        vr_type = ctypes.c_uint * 1
        self._vr_in = vr_type(self._vr[input_name])
        # the second output: V_eff when the FMU has it, else the tip output again (do_step then returns NaN)
        second = "V_eff" if self._has_effective_input else output_name
        self._vr_out = (ctypes.c_uint * 2)(self._vr[output_name], self._vr[second])
        self._n_in, self._n_out = ctypes.c_size_t(1), ctypes.c_size_t(2)
        self._u = (ctypes.c_double * 1)()
        self._y = (ctypes.c_double * 2)()
        self._t_arg, self._h_arg = ctypes.c_double(), ctypes.c_double()
        try:
            self._initialize()
        except Exception as exc:  # fmpy raises FMICallException (an Exception) on fmi2Error
            self.close()
            raise FmuError(f"{self.path}: initialisation failed ({exc})") from exc

    def _initialize(self) -> None:
        fmu = self._fmu
        if self.hysteresis is not None:
            fmu.setBoolean([self._vr["hysteresis"]], [self.hysteresis])
        unknown = sorted(set(self.parameters) - set(self._vr))
        if unknown:
            raise FmuError(f"{self.path}: the FMU has no parameter {unknown[0]!r}")
        for name, value in self.parameters.items():
            setter = {"Boolean": fmu.setBoolean, "Integer": fmu.setInteger}.get(self._variables[name].type, fmu.setReal)
            setter([self._vr[name]], [value])
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        self._component = ctypes.c_void_p(fmu.component)
        self._t, self._h = 0.0, math.nan
        # everything do_step hands to C, fetched with one attribute lookup per step
        self._calls = (self._set_real, self._do_step, self._get_real, self._component, self._vr_in, self._n_in,
                       self._u, self._vr_out, self._n_out, self._y, self._t_arg, self._h_arg, self._output_scale,
                       self._has_effective_input)

    def reset(self) -> None:
        """Back to the initial state (``fmi2Reset``), with :attr:`hysteresis` and :attr:`parameters`."""
        self._fmu.reset()
        self._initialize()

    def do_step(self, V: float, h: float) -> tuple[float, float]:
        """Hold V (volts) over h seconds; returns (tip displacement m, V_eff V, NaN without V_eff) at the step's end."""
        set_real, do_step, get_real, comp, vr_in, n_in, u, vr_out, n_out, y, t_arg, h_arg, scale, eff = self._calls
        u[0] = V
        t_arg.value = self._t
        if h != self._h:  # the loop's h is constant: convert it once
            h_arg.value = self._h = h
        status = set_real(comp, vr_in, n_in, u)
        if status <= 1:  # fmi2Warning (a clamped input): the step's result is valid
            status = max(status, do_step(comp, t_arg, h_arg, 1))
        if status <= 1:
            status = max(status, get_real(comp, vr_out, n_out, y))
        if status > 1:
            raise FmuError(f"{self.path.name}: fmi2{_STATUS[status]} at t = {self._t:.6g} s (V = {V!r}, h = {h!r})")
        self._t += h
        if scale == 1.0 and eff:
            return y[0], y[1]
        return y[0] * scale, y[1] if eff else math.nan

    def close(self) -> None:
        """Terminate and free the instance and remove the extracted files (idempotent)."""
        fmu, self._fmu = self._fmu, None
        if fmu is None:
            return
        try:
            fmu.terminate()  # refused (fmi2Error) if the instance never initialised: free it anyway
        except Exception:
            pass
        finally:
            fmu.freeInstance()
            shutil.rmtree(self._unzipdir, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


#: Loop samples run between two hand-overs to the sink (``run_loop``): 65,536 samples of the eight
#: columns as Python floats take ~20 MB.
CHUNK_SAMPLES = 65_536


def run_loop(plant, controller, sensor, amplifier, reference_um, dt_s: float,
             computation_delay_samples: int = D.COMPUTATION_DELAY_SAMPLES, *, n_samples: int | None = None, sink=None,
             chunk_samples: int | None = None, max_abs_y_um: float = math.inf, max_abs_V_eff_V: float = math.inf):
    """Run the fixed-rate loop over the whole reference, in chunks; returns the time series.

    Parameters
    ----------
    plant : FmuPlant or models.reference.ReferencePlant
        Anything with ``reset()`` and ``do_step(V, h) -> (tip_m, V_eff)``.
    controller : object with ``reset()`` and ``step(r_um, y_meas_um) -> V_cmd``
        A controller behind a hysteresis canceller also has ``V_hat_V``: the voltage its linear part
        commanded at the last step (``testbench.controllers``).
    sensor, amplifier : testbench.blocks.Sensor, Amplifier
    reference_um : ndarray of shape (n,), or callable
        Reference r(t_k) at t_k = k dt_s, um; or a function of the sample times (s, an ndarray) that
        returns the reference there (e.g. ``Command.reference``), evaluated chunk by chunk for
        ``k < n_samples``.
    dt_s : float
        Loop period, s.
    computation_delay_samples : int, optional
        d >= 0: the command computed at sample k reaches the amplifier at sample k + d (dSPACE-like
        hardware applies it one sample later: d = 1); before sample d the amplifier is commanded 0 V,
        i.e. holds its initial output. Default 0.
    n_samples : int, optional
        Number of samples when ``reference_um`` is a function (required then; ignored otherwise).
    sink : callable, optional
        Called with each chunk in order: a dict of ``LOOP_COLUMNS`` to float ndarrays of one length
        (at most ``chunk_samples``). None (default): the chunks are collected into one DataFrame.
    chunk_samples : int, optional
        Samples per chunk (default: :data:`CHUNK_SAMPLES`). The blocks' states, the delay line and the
        plant carry over from chunk to chunk: the result does not depend on it.
    max_abs_y_um, max_abs_V_eff_V : float, optional
        Bounded-response check (default: none), as :class:`Loop`.

    Returns
    -------
    pandas.DataFrame or float
        Without a sink: :func:`loop_frame` of the chunks (n rows, columns ``LOOP_COLUMNS``, units in the
        names: ``V_hat_V`` is the linear compensator's command before the canceller (``V_cmd_V`` for a
        controller without ``V_hat_V``), ``V_cmd_V`` the controller's command computed at sample k,
        ``V_V`` the amplifier's output over ``[t_k, t_k+1)``). With a sink: the wall time of the loop
        alone, s.
    """
    if callable(reference_um):
        n = operator.index(n_samples)
    else:
        reference_um = np.asarray(reference_um, dtype=float)
        n = len(reference_um)
    loop = Loop(plant, controller, sensor, amplifier, dt_s, computation_delay_samples,
                max_abs_y_um=max_abs_y_um, max_abs_V_eff_V=max_abs_V_eff_V)
    chunks = []
    loop.advance(reference_um, n, sink if sink is not None else chunks.append, chunk_samples)
    return loop.wall_s if sink is not None else loop_frame(chunks, loop)


def loop_frame(chunks: list[dict], loop: "Loop") -> pd.DataFrame:
    """The chunks a :class:`Loop` handed over, as one DataFrame of ``LOOP_COLUMNS``.

    ``attrs["wall_s"]`` is the loop's wall time so far, s; ``attrs["unbounded_at_s"]`` the time it left
    its bounds, s (None for a loop that stayed bounded).
    """
    df = pd.DataFrame({c: np.concatenate([part[c] for part in chunks]) if chunks else np.zeros(0)
                       for c in LOOP_COLUMNS}, copy=False)  # the columns are new arrays: kept, not copied
    df.attrs["wall_s"] = loop.wall_s
    df.attrs["unbounded_at_s"] = loop.unbounded_at_s
    return df


def _column(values: list, m: int) -> np.ndarray:
    """The first ``m`` samples of a chunk's list as an array (the list is cut only when the loop stopped early)."""
    return np.array(values if m == len(values) else values[:m], dtype=float)



def delay_samples(computation_delay_samples) -> int:
    """A loop's computation delay as an int, checked (>= 0): :class:`Loop`'s and the native engine's."""
    d = operator.index(computation_delay_samples)
    if d < 0:
        raise ValueError(f"computation_delay_samples must be >= 0, got {d}")
    return d


def advance_counts(done: int, n_samples, chunk_samples, sensor) -> tuple[int, int]:
    """``(n, chunk)`` of a loop's ``advance`` after ``done`` samples, checked: a chunk of at least one sample, and
    a sensor whose noise sequence (``n_samples``, if it has one) reaches ``done + n``."""
    n = operator.index(n_samples)
    chunk = operator.index(CHUNK_SAMPLES if chunk_samples is None else chunk_samples)
    if chunk < 1:
        raise ValueError(f"chunk_samples must be >= 1, got {chunk}")
    if getattr(sensor, "n_samples", done + n) < done + n:
        raise ValueError(f"the sensor's noise sequence has {sensor.n_samples} samples, the reference {done + n}")
    return n, chunk

class Loop:
    """The fixed-rate loop of one run, advanced segment by segment (:meth:`advance`).

    The blocks are reset when the loop is made; then the blocks' states, the delay line and the plant
    carry over from one call of :meth:`advance` to the next, so a run advanced in pieces is, sample for
    sample, the run made in one piece (how the runner extends a step's record until its settling is
    verified without running it again from the start).

    Parameters
    ----------
    plant, controller, sensor, amplifier, dt_s, computation_delay_samples
        As :func:`run_loop`.
    max_abs_y_um, max_abs_V_eff_V : float, optional
        Bounded-response check (default: none): after every block of
        :data:`~piezobench.defaults.BOUND_CHECK_SAMPLES` samples, counted from sample 0 wherever a
        segment starts, and at the end of each :meth:`advance` (a segment that ends inside a block checks
        the part it ran), a loop whose |tip displacement| (um) or |V_eff| (V) exceeded its bound within
        the block stops; its series then ends with that block and :attr:`unbounded_at_s` is the block's
        end time. A loop advanced in pieces thus stops in the block where the loop run in one piece stops,
        or at the end of an earlier piece inside that block. The samples themselves run unchanged: the
        check is a max/min over each block's stored values.

    Attributes
    ----------
    samples : int
        Samples run so far.
    wall_s : float
        Wall time of the loop alone so far, s.
    unbounded_at_s : float or None
        When the response left its bounds, s (None while it stays bounded; the loop then runs no more).
    """

    def __init__(self, plant, controller, sensor, amplifier, dt_s: float,
                 computation_delay_samples: int = D.COMPUTATION_DELAY_SAMPLES, *,
                 max_abs_y_um: float = math.inf, max_abs_V_eff_V: float = math.inf):
        d = delay_samples(computation_delay_samples)
        self._blocks = plant, controller, sensor, amplifier
        self.dt_s, self.delay = float(dt_s), d
        self._bound_m, self._bound_V = max_abs_y_um * 1e-6, max_abs_V_eff_V
        for block in self._blocks:
            block.reset()
        self._pending = collections.deque([0.0] * d)  # commands computed but not applied yet, oldest first
        self._y = 0.0
        self.samples, self.wall_s, self.unbounded_at_s = 0, 0.0, None

    def advance(self, reference_um, n_samples: int, sink, chunk_samples: int | None = None) -> None:
        """Run the next ``n_samples`` samples (none once the loop left its bounds), handing them to ``sink``.

        Parameters
        ----------
        reference_um : callable or ndarray
            A function of the sample times (s, an ndarray) that returns r there, um (evaluated chunk by
            chunk); or the segment's ``n_samples`` values of r.
        n_samples : int
            Samples to run.
        sink : callable
            Called with each chunk in order: a dict of ``LOOP_COLUMNS`` to float ndarrays of one length.
        chunk_samples : int, optional
            Samples per chunk (default: :data:`CHUNK_SAMPLES`); the result does not depend on it.
        """
        plant, controller, sensor, amplifier = self._blocks
        n, chunk = advance_counts(self.samples, n_samples, chunk_samples, sensor)
        if self.unbounded_at_s is not None:
            return
        dt_s, d, pending, y = self.dt_s, self.delay, self._pending, self._y
        with_v_hat = hasattr(controller, "V_hat_V")
        sense, control, amplify, step = sensor.step, controller.step, amplifier.step, plant.do_step
        bound_m, bound_V, block = self._bound_m, self._bound_V, D.BOUND_CHECK_SAMPLES
        start = self.samples
        for c0 in range(0, n, chunk):
            k0 = start + c0  # the chunk's first sample of the run
            t = np.arange(k0, k0 + min(chunk, n - c0)) * dt_s
            r_array = (np.array(reference_um(t), dtype=float) if callable(reference_um)
                       else np.array(reference_um[c0:c0 + t.size], dtype=float))  # a copy: the sink keeps it
            r = r_array.tolist()
            m = len(r)
            y_m, y_meas, v_cmd, v_out, v_eff = ([0.0] * m for _ in range(5))
            v_hat = [0.0] * m if with_v_hat else v_cmd
            t0 = time.perf_counter()
            b0 = 0
            while b0 < m:
                b1 = min(m, b0 + block - (k0 + b0) % block)  # blocks of the run, wherever the chunk starts
                for k in range(b0, b1):  # each signal stored once, as its block returns it
                    y_m[k] = y
                    y_meas[k] = ym = sense(y)
                    v_cmd[k] = vc = control(r[k], ym)
                    if with_v_hat:
                        v_hat[k] = controller.V_hat_V
                    if d:
                        pending.append(vc)
                        vc = pending.popleft()
                    v_out[k] = v = amplify(vc)
                    y, v_eff[k] = step(v, dt_s)
                # the bounded-response check, on the block's extremes and the state after it (an FMU without
                # V_eff gives NaN there: that bound is checked only when one is given)
                block_y, block_v = y_m[b0:b1], v_eff[b0:b1]
                if not (max(max(block_y), -min(block_y), abs(y)) <= bound_m
                        and (bound_V == math.inf or max(max(block_v), -min(block_v)) <= bound_V)):
                    m, self.unbounded_at_s = b1, (k0 + b1) * dt_s
                    break
                b0 = b1
            self.wall_s += time.perf_counter() - t0
            self.samples += m
            self._y = y
            V_cmd = _column(v_cmd, m)
            sink({"t_s": t[:m], "r_um": r_array[:m], "y_um": _column(y_m, m) * 1e6, "y_meas_um": _column(y_meas, m),
                  "V_hat_V": V_cmd if v_hat is v_cmd else _column(v_hat, m),  # without a canceller V_hat is V_cmd
                  "V_cmd_V": V_cmd, "V_V": _column(v_out, m), "V_eff_V": _column(v_eff, m)})
            if self.unbounded_at_s is not None:
                return
