"""The errors of the deployment side; each CLI maps them to its exit status (torch-free)."""

from __future__ import annotations


class ModelInputError(ValueError):
    """The ONNX model or an input does not fit the contract (wrong file, dtype, rank, size)."""


class ExportError(RuntimeError):
    """The exporter or `onnx.checker` failed: no model was written (exit 3 of the CLI)."""


class ProviderUnavailableError(RuntimeError):
    """The requested ONNX Runtime execution provider is not in this onnxruntime build."""


class ParityError(RuntimeError):
    """ONNX Runtime and the PyTorch path disagree by more than the tolerance."""


class OutputPathError(ValueError):
    """An output path cannot be written; found before any work is done (exit 2 of the CLIs)."""


class OutputWriteError(RuntimeError):
    """Writing an output failed after the work began; the message names the path (ground station: exit 1)."""
