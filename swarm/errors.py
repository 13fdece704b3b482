"""The one error type for bad input: config, files and messages."""


class InputError(ValueError):
    """Bad user input. The message names the key, field or file and what was expected.

    The CLI prints it on one line and exits with status 2.
    """
