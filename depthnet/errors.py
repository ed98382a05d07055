"""The errors of the command line and the deployment side, and the one rule that tells bad input
from a bug (standard library only).

`InputError` marks the exceptions that always mean bad input: a value, file or output path the
user gave. Each of these classes derives from it (and keeps its ordinary base): ``ConfigError``
(depthnet.config_checks), ``DataError`` (depthnet.data.io), `ModelInputError`,
`ProviderUnavailableError`, `OutputPathError`, `OutputWriteError`, ``BoxesFileError``
(depthnet.station.boxes), ``SourceError`` (depthnet.station.sources), ``ImageError``
(depthnet.api), ``DetectorError`` (depthnet.runtime.detector), ``RunDirError``
(depthnet.training.rundir).

`user_message` is the rule of the error boundary (depthnet/cli.py): it gives the one-line message
of an exception that is bad input, None for a bug. Bad input is

* an `InputError`;
* a ``FileNotFoundError``, ``PermissionError``, ``IsADirectoryError`` or ``NotADirectoryError``
  (`FILE_ERRORS`): a file the user named that cannot be opened;
* a ``ValueError`` raised by depthnet's own code (the innermost frame of its traceback is in the
  depthnet package): the validation of a value, which names it;
* omegaconf's ``MissingMandatoryValue`` (a required ``???`` key) and its validation errors (a value
  of the wrong type for a key).

Anything else (a ``TypeError``, ``KeyError``, an error inside numpy or torch) is a bug and keeps its
traceback.
"""

from __future__ import annotations

import os

_PACKAGE = os.path.dirname(os.path.abspath(__file__))


class InputError(Exception):
    """Bad input from the user: the message names the value and where it came from."""


class ModelInputError(InputError, ValueError):
    """The ONNX model or an input does not fit the contract (wrong file, dtype, rank, size)."""


class ExportError(RuntimeError):
    """The exporter or `onnx.checker` failed: no model was written (exit 3 of the CLI)."""


class ProviderUnavailableError(InputError, RuntimeError):
    """The requested ONNX Runtime execution provider is not in this onnxruntime build."""


class ParityError(RuntimeError):
    """ONNX Runtime and the PyTorch path disagree by more than the tolerance."""


class OutputPathError(InputError, ValueError):
    """An output path cannot be written; found before any work is done (exit 2 of the CLIs)."""


class OutputWriteError(InputError, RuntimeError):
    """Writing an output failed after the work began; the message names the path (ground station: exit 1)."""


#: OSErrors about a file the user named
FILE_ERRORS = (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError)


def _raised_in_package(exc: BaseException) -> bool:
    """True when the innermost frame of `exc`'s traceback is depthnet's code."""
    tb = exc.__traceback__
    if tb is None:
        return False
    while tb.tb_next is not None:
        tb = tb.tb_next
    filename = os.path.abspath(tb.tb_frame.f_code.co_filename)
    return filename.startswith(_PACKAGE + os.sep)


def _omegaconf_message(exc: BaseException) -> str | None:
    """The message of omegaconf's missing-value and validation errors, naming the key."""
    names = {c.__name__ for c in type(exc).__mro__}
    if not names & {"MissingMandatoryValue", "ValidationError"} or "omegaconf" not in type(exc).__module__:
        return None
    key = getattr(exc, "full_key", None) or getattr(exc, "key", None)
    if "MissingMandatoryValue" in names:
        return f"{key} is required: give {key}=VALUE" if key else str(exc)
    text = str(exc).split("\n")[0]
    return f"{key}: {text}" if key and str(key) not in text else text


def _file_message(exc: OSError) -> str:
    reason = exc.strerror or str(exc)
    if exc.filename is None:
        return str(exc)
    return f"{exc.filename}: {reason}" if reason else str(exc.filename)


def user_message(exc: BaseException) -> str | None:
    """The one-line message of `exc` when it is bad input (the module docstring), else None."""
    if isinstance(exc, FILE_ERRORS) and not isinstance(exc, InputError):
        # FileNotFoundError("checkpoint not found: X") has no errno: its text is the message
        return _file_message(exc) if exc.errno is not None else str(exc)
    if isinstance(exc, InputError) or (isinstance(exc, ValueError) and _raised_in_package(exc)):
        return str(exc) or type(exc).__name__
    return _omegaconf_message(exc)


def error_line(prog: str, message: object) -> str:
    """``PROG: error: MESSAGE`` (argparse's form), without a second ``error:`` the message
    may already start with."""
    text = str(message).strip()
    while text.lower().startswith("error:"):
        text = text[len("error:") :].strip()
    return f"{prog}: error: {text}"
