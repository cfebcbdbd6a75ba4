"""The library's own exceptions: what a caller can catch without knowing which module raised it.

Every one is a `JaxraceError`; the command line turns any of them into one line on stderr and exit code 2.
Where an old caller caught ValueError, the class is a ValueError too.
"""


class JaxraceError(Exception):
    """Base class: bad input or a file that does not fit, reported in one line that names the problem."""


class ExportError(JaxraceError, ValueError):
    """A parameter file or saved training state is missing, malformed, or not what was expected."""


class LapTableError(JaxraceError, ValueError):
    """A lap table that cannot be used: missing, malformed, or measured in another resource mode."""


class ConfigError(JaxraceError, ValueError):
    """A configuration or a request that cannot run (an unknown preset, a mismatched warm start, ...)."""


class ResumeError(JaxraceError):
    """A saved training position that cannot be continued (absent, another run's, damaged)."""


class MeasurementError(JaxraceError):
    """A measurement that produced nothing usable (e.g. a driver that completed no lap)."""


class LapsFileError(JaxraceError, ValueError):
    """A lap CSV of a human race that cannot be read."""


class DisplayError(JaxraceError):
    """No window can be opened (human play needs a display and pygame)."""
