"""An FMU instance for the FMU tests: instantiated through fmpy with a logger that records every message."""

from fmpy import calloc, free
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)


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
