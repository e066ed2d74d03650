"""The error type for problems a user caused (bad input), reported by the CLI as one line."""


class SatsfmError(Exception):
    """Invalid user input: a missing folder, an unreadable file, a raster without CRS, ...

    The message names the offending path or value and says what was expected; the CLI prints it as
    a single line and exits with a non-zero code instead of showing a traceback.
    """
