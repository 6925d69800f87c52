"""Domain errors. The CLI turns each into one red line and a non-zero exit code."""


class CardbotError(Exception):
    """Base of every expected failure; the message says what is wrong and what to do."""

    exit_code = 1


class ConfigError(CardbotError):
    """A settings file, environment variable or flag has a bad value."""

    exit_code = 2


class CameraUnavailable(CardbotError):
    """A camera source cannot be opened or stopped giving frames."""

    exit_code = 3


class BadInput(CardbotError):
    """The user's input (an instruction, a file) cannot be used."""

    exit_code = 2
