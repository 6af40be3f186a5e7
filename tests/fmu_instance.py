"""An FMU instance for the FMU tests: instantiated through fmpy with a logger that records every message."""

import pytest
from fmpy import calloc, free
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)


#: The status an FMI 2.0 or 3.0 function returns on error (fmi2Error = fmi3Error = 3).
ERROR = 3


def rejected(messages: list, call, *args, match: str | None = None) -> list:
    """Run ``call(*args)``, which must fail with the error status and log only error messages (one containing
    ``match``) into ``messages``, the instance's log; returns the new messages."""
    before = len(messages)
    with pytest.raises(FMICallException) as e:
        call(*args)
    assert e.value.status == ERROR
    new = messages[before:]
    assert new and all(m[0] == ERROR and m[1] == "logStatusError" for m in new), new
    if match:
        assert any(match in m[2] for m in new), new
    return new


class LoggedInstance:
    """``fmu``: the instantiated FMU2Slave; ``messages``: its log as (status, category, message) tuples."""

    def __init__(self, md, unzipped, name="plant", logging_on=False):
        self.messages = []
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.fmu.instantiate(callbacks=self.callbacks, loggingOn=logging_on)
        self.t = 0.0

    def _log(self, env, name, status, category, message):
        self.messages.append((status, category.decode(), message.decode()))
