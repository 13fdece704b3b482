"""The one error type for bad input: config, files and messages."""

import importlib


class InputError(ValueError):
    """Bad user input. The message names the key, field or file and what was expected.

    The CLI prints it on one line and exits with status 2: line breaks and other control
    characters that the input itself brought into the message are shown escaped.
    """

    def __init__(self, message: str = "", *args):
        super().__init__(_one_line(str(message)), *args)


def _one_line(text: str) -> str:
    text = text.strip()
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def require(module: str, extra: str = "planner",
            why: str = "the allocator, simulator, recording and reports need it"):
    """Import an optional dependency, or fail with a one-line hint naming the extra.

    The onboard install (vehicle and sensor agents) leaves out the planner's, recorder's
    and reports' dependencies (OR-Tools, rerun-sdk, matplotlib); see docs/deploy.md. Dask
    (``--cluster``) is the ``cluster`` extra.
    """
    try:
        return importlib.import_module(module)
    except ImportError:
        raise InputError(f"{module.split('.')[0]} is not installed ({why}): "
                         f"pip install 'plume-swarm[{extra}]'") from None
