"""Errors the package raises for bad input; the command line turns them into exit status 2."""


class BrachiationError(Exception):
    """Base class of the package's own errors."""


class ConfigError(BrachiationError, ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range.

    The message is one line and names the culprit (the key, the file, the column).
    """


class FMUError(BrachiationError, RuntimeError):
    """The FMU could not be built, loaded or stepped."""


class ModelicaToolError(BrachiationError, RuntimeError):
    """The Modelica tool (:mod:`brachiation_cosim.modelica_tool`) is missing or failed."""


class NativeError(BrachiationError, RuntimeError):
    """The compiled kernels (:mod:`brachiation_cosim.native`) could not be built or loaded.

    The numpy code runs instead; a kernel called directly raises this with the cause.
    """


class ControllerError(BrachiationError, RuntimeError):
    """A controller returned what the loop cannot apply (a non-finite torque)."""


class AnalysisError(BrachiationError, RuntimeError):
    """An analysis computation (e.g. the free swing's integration) failed."""


class OutputError(BrachiationError, OSError):
    """An output folder cannot be written (e.g. another run is writing into it)."""
