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
"""

from __future__ import annotations

import collections
import ctypes
import math
import operator
import shutil
import time
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from piezobench import defaults as D
from piezobench.errors import FmuError

__all__ = ["FmuPlant", "FmuError", "run_loop", "LOOP_COLUMNS"]

LOOP_COLUMNS = ("t_s", "r_um", "y_um", "y_meas_um", "V_hat_V", "V_cmd_V", "V_V", "V_eff_V")

_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")


class FmuPlant:
    """The bimorph plant FMU, loaded with fmpy and stepped through raw FMI 2.0 calls.

    Parameters
    ----------
    fmu_path : str or Path
        BimorphPlant.fmu (``fmus.export.export_fmu``).
    hysteresis : bool
        Value of the FMU's ``hysteresis`` parameter.
    instance_name : str
        FMI instance name (several instances may live in one process).
    parameters : mapping of str to float, optional
        Real parameters set before each initialisation (e.g. ``frequency_1``, ``gain_scale``); the others
        keep their start values. :attr:`parameters` may be replaced between runs: :meth:`reset` applies it.
    """

    def __init__(self, fmu_path, hysteresis: bool = True, instance_name: str = "plant", parameters=None):
        self.path = Path(fmu_path)
        self.parameters = dict(parameters or {})
        self._fmu = None
        try:
            md = read_model_description(str(self.path))
        except (OSError, zipfile.BadZipFile, ValueError) as exc:
            raise FmuError(f"{self.path}: not a readable FMU ({exc})") from exc
        self._vr = {v.name: v.valueReference for v in md.modelVariables}
        for name in ("V", "tip_displacement", "V_eff", "hysteresis"):
            if name not in self._vr:
                raise FmuError(f"{self.path}: the FMU has no variable {name!r}")
        if md.coSimulation is None:
            raise FmuError(f"{self.path}: not a Co-Simulation FMU")
        self._unzipdir = extract(str(self.path))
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
        self._vr_in = vr_type(self._vr["V"])
        self._vr_out = (ctypes.c_uint * 2)(self._vr["tip_displacement"], self._vr["V_eff"])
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
        fmu.setBoolean([self._vr["hysteresis"]], [self.hysteresis])
        if self.parameters:
            unknown = sorted(set(self.parameters) - set(self._vr))
            if unknown:
                raise FmuError(f"{self.path}: the FMU has no parameter {unknown[0]!r}")
            fmu.setReal([self._vr[k] for k in self.parameters], [float(v) for v in self.parameters.values()])
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        self._component = ctypes.c_void_p(fmu.component)
        self._t, self._h = 0.0, math.nan
        # everything do_step hands to C, fetched with one attribute lookup per step
        self._calls = (self._set_real, self._do_step, self._get_real, self._component, self._vr_in, self._n_in,
                       self._u, self._vr_out, self._n_out, self._y, self._t_arg, self._h_arg)

    def reset(self) -> None:
        """Back to the initial state (``fmi2Reset``), with :attr:`hysteresis` and :attr:`parameters`."""
        self._fmu.reset()
        self._initialize()

    def do_step(self, V: float, h: float) -> tuple[float, float]:
        """Hold V (volts) over h seconds; returns (tip displacement m, V_eff V) at the step's end."""
        set_real, do_step, get_real, comp, vr_in, n_in, u, vr_out, n_out, y, t_arg, h_arg = self._calls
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
        return y[0], y[1]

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


def run_loop(plant, controller, sensor, amplifier, reference_um: np.ndarray, dt_s: float,
             computation_delay_samples: int = 0, max_abs_y_um: float = math.inf,
             max_abs_V_eff_V: float = math.inf) -> pd.DataFrame:
    """Run the fixed-rate loop over the whole reference; returns the time series.

    Parameters
    ----------
    plant : FmuPlant or models.reference.ReferencePlant
        Anything with ``reset()`` and ``do_step(V, h) -> (tip_m, V_eff)``.
    controller : object with ``reset()`` and ``step(r_um, y_meas_um) -> V_cmd``
        A controller behind a hysteresis canceller also has ``V_hat_V``: the voltage its linear part
        commanded at the last step (``testbench.controllers``).
    sensor, amplifier : testbench.blocks.Sensor, Amplifier
    reference_um : ndarray, shape (n,)
        Reference r(t_k) at t_k = k dt_s, um.
    dt_s : float
        Loop period, s.
    computation_delay_samples : int, optional
        d >= 0: the command computed at sample k reaches the amplifier at sample k + d (dSPACE-like
        hardware applies it one sample later: d = 1); before sample d the amplifier is commanded 0 V,
        i.e. holds its initial output. Default 0.
    max_abs_y_um, max_abs_V_eff_V : float, optional
        Bounded-response check (default: none): after every block of
        :data:`~piezobench.defaults.BOUND_CHECK_SAMPLES` samples, a loop whose |tip displacement| (um) or
        |V_eff| (V) exceeded its bound within the block stops; the series then ends with that block and
        ``attrs["unbounded_at_s"]`` is its end time (None for a run that stayed bounded). The samples
        themselves run unchanged: the check is a max/min over each block's stored values.

    Returns
    -------
    pandas.DataFrame
        n rows, columns ``LOOP_COLUMNS`` (units in the names): ``V_hat_V`` is the linear compensator's
        command before the canceller (``V_cmd_V`` for a controller without ``V_hat_V``), ``V_cmd_V``
        the controller's command computed at sample k, ``V_V`` the amplifier's output over
        ``[t_k, t_k+1)``; ``attrs["wall_s"]`` is the wall time of the loop alone.
    """
    d = operator.index(computation_delay_samples)
    if d < 0:
        raise ValueError(f"computation_delay_samples must be >= 0, got {d}")
    r = np.asarray(reference_um, dtype=float).tolist()
    n = len(r)
    if getattr(sensor, "n_samples", n) < n:
        raise ValueError(f"the sensor's noise sequence has {sensor.n_samples} samples, the reference {n}")
    for block in (plant, controller, sensor, amplifier):
        block.reset()
    y_m, y_meas, v_cmd, v_out, v_eff = ([0.0] * n for _ in range(5))
    with_v_hat = hasattr(controller, "V_hat_V")
    v_hat = [0.0] * n if with_v_hat else v_cmd
    pending = collections.deque([0.0] * d)  # commands computed but not applied yet, oldest first
    sense, control, amplify, step = sensor.step, controller.step, amplifier.step, plant.do_step
    y = 0.0
    bound_m, block = max_abs_y_um * 1e-6, D.BOUND_CHECK_SAMPLES
    unbounded_at = None
    t0 = time.perf_counter()
    for k0 in range(0, n, block):
        for k in range(k0, min(k0 + block, n)):  # each signal stored once, as its block returns it; y in um later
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
        block_y, block_v = y_m[k0:k + 1], v_eff[k0:k + 1]  # the block's extremes, and the state after it
        if not (max(max(block_y), -min(block_y), abs(y)) <= bound_m
                and max(max(block_v), -min(block_v)) <= max_abs_V_eff_V):
            n, unbounded_at = k + 1, (k + 1) * dt_s
            break
    wall = time.perf_counter() - t0
    df = pd.DataFrame({"t_s": np.arange(n) * dt_s, "r_um": r[:n], "y_um": np.array(y_m[:n]) * 1e6,
                       "y_meas_um": y_meas[:n], "V_hat_V": v_hat[:n], "V_cmd_V": v_cmd[:n], "V_V": v_out[:n],
                       "V_eff_V": v_eff[:n]})
    df.attrs["wall_s"] = wall
    df.attrs["unbounded_at_s"] = unbounded_at
    return df
