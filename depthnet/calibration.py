"""Linear depth correction D_c = c_o + c_s * D [Part 2 §2.3, eq. 3].

A network trained on NYU keeps the *order* of depths in a new room but not their metric
values; the paper fits an offset ``c_o`` and a slope ``c_s`` by least squares between the
raw network output and physically measured distances (its room/camera gave
``c_o = 1.29``, ``c_s = -0.89``, kept here as :data:`PAPER_PRESET`).

Calibration file (YAML), written by :meth:`CalibrationResult.to_yaml` and read by
:meth:`LinearCorrection.from_yaml` (inference and export only need ``c_o`` and ``c_s``)::

    c_o: float            # offset, metres                       (required)
    c_s: float            # slope, dimensionless                 (required)
    fitted_on: str|null   # where the pairs came from (csv path, free text)
    n_points: int         # number of (predicted, measured) pairs, 0 for a preset
    r2: float|null        # coefficient of determination of the fit
    rmse_before: float|null  # RMSE(predicted, measured), metres, before correction
    rmse_after: float|null   # RMSE(corrected, measured), metres
    robust: bool          # True when fitted with the Huber IRLS estimator

Pairs are distances in metres: both values must be positive and at most `MAX_DISTANCE`
(a value beyond it is a unit or column mix-up, and values of 1e200 m overflow the statistics); a
fit whose coefficients or statistics are not finite is refused. Nothing is written then.

Robust fit: Huber M-estimator by iteratively re-weighted least squares (tuning constant
k = 1.345, residual scale re-estimated every iteration as 1.4826 * MAD), started from the
Theil-Sen line (median of pairwise slopes), which tolerates ~29% gross outliers, so IRLS
starts inside the basin of the clean line rather than from the outlier-pulled LS fit.

CLI::

    python -m depthnet.calibration fit --pairs pairs.csv [--robust] [--out calib.yaml] [--plot fit.png]
    python -m depthnet.calibration preset paper --out calib.yaml

What the console shows also goes to ``<out stem>.log`` next to ``--out`` (`depthnet.logs`);
``--plot`` draws the fit (`depthnet.plots.calibration_figure`, PNG and PDF; needs matplotlib).
"""

from __future__ import annotations

import argparse
import csv
import io
import logging
import math
import sys
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from depthnet import plots
from depthnet.config_checks import ConfigError, output_path
from depthnet.errors import error_line
from depthnet.files import write_text_atomic
from depthnet.logs import logging_to

log = logging.getLogger("depthnet.calibration")  # also when run as __main__ (python -m)
HUBER_K = 1.345
MAD_TO_SIGMA = 1.4826
#: metres: the largest distance a pair may hold (a depth network's range is tens of metres)
MAX_DISTANCE = 1000.0

YAML_FIELDS = ("c_o", "c_s", "fitted_on", "n_points", "r2", "rmse_before", "rmse_after", "robust")


class DepthOrderingWarning(UserWarning):
    """The fitted slope is negative: larger network output means a *closer* object."""


@dataclass
class LinearCorrection:
    """D_c = c_o + c_s * D (the network's paper, eq. 3)."""

    c_o: float = 0.0
    c_s: float = 1.0

    @classmethod
    def identity(cls) -> LinearCorrection:
        return cls(0.0, 1.0)

    def apply(self, depth):
        """Correct a depth value or map; numpy arrays, torch tensors and floats keep their type."""
        if depth is None:
            return None
        if isinstance(depth, (int, float)):
            return float(self.c_o + self.c_s * depth)
        return depth * self.c_s + self.c_o

    __call__ = apply

    def slope_warning(self, source: str | Path) -> str | None:
        """The warning for a correction from `source` whose slope c_s <= 0 (None when c_s > 0).

        c_s < 0 inverts the depth order, and D_c = c_o + c_s * D <= 0 from D = -c_o / c_s on (the
        preset of the network's paper, c_o = 1.29, c_s = -0.89: beyond 1.45 m); c_s = 0 makes
        every corrected depth c_o."""
        if self.c_s > 0:
            return None
        if self.c_s == 0:
            return (
                f"{source}: c_s = 0: every corrected depth is c_o = {self.c_o:g} m, whatever the network sees"
            )
        limit = -self.c_o / self.c_s
        beyond = (
            f"D_c <= 0 for every network depth D >= {limit:.3g} m"
            if limit > 0
            else "D_c <= 0 for every network depth"
        )
        return (
            f"{source}: c_s = {self.c_s:g} < 0 inverts the depth order (a larger network depth becomes a closer "
            f"object) and {beyond}; fitted for one room and camera (as the network's paper's c_o = 1.29, "
            f"c_s = -0.89), it gives wrong distances elsewhere"
        )

    def to_yaml(self, path: str | Path, **metadata: Any) -> None:
        """Write the calibration file; ``metadata`` fills the optional schema fields."""
        unknown = set(metadata) - set(YAML_FIELDS[2:])
        if unknown:
            raise TypeError(f"unknown calibration fields: {sorted(unknown)}")
        doc = {
            "c_o": float(self.c_o),
            "c_s": float(self.c_s),
            "fitted_on": None,
            "n_points": 0,
            "r2": None,
            "rmse_before": None,
            "rmse_after": None,
            "robust": False,
        }
        doc.update(metadata)
        write_text_atomic(path, yaml.safe_dump(doc, sort_keys=False))  # a failed write keeps the old file

    @classmethod
    def from_yaml(cls, path: str | Path) -> LinearCorrection:
        """Read ``c_o`` and ``c_s`` from a calibration file; ValueError names file and field."""
        path = Path(path)
        try:
            doc = yaml.safe_load(path.read_text())
        except yaml.YAMLError as exc:
            raise ValueError(f"{path}: not valid YAML ({exc})") from exc
        except OSError as exc:
            raise ValueError(f"{path}: cannot read the calibration file ({exc.strerror or exc})") from None
        except UnicodeDecodeError:
            raise ValueError(f"{path}: not a calibration YAML (not UTF-8 text)") from None
        if not isinstance(doc, dict):
            raise ValueError(f"{path}: expected a mapping with fields c_o and c_s, got {type(doc).__name__}")
        values = {}
        for name in ("c_o", "c_s"):
            if name not in doc:
                raise ValueError(f"{path}: missing required field '{name}'")
            value = doc[name]
            if isinstance(value, str):  # YAML 1.1 (PyYAML) reads a hand-written 1e-3 as a string
                try:
                    value = float(value)
                except ValueError:
                    pass
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{path}: field '{name}' must be a finite number, got {value!r}")
            values[name] = float(value)
        return cls(**values)


PAPER_PRESET = LinearCorrection(1.29, -0.89)
PRESETS = {"paper": PAPER_PRESET, "identity": LinearCorrection.identity()}


@dataclass
class CalibrationResult:
    """A fitted correction and how well it fits (all errors in metres)."""

    correction: LinearCorrection
    n_points: int
    r2: float | None
    rmse_before: float
    rmse_after: float
    loo_rmse: float | None
    robust: bool
    weights: np.ndarray = field(repr=False)
    fitted_on: str | None = None
    predicted: np.ndarray | None = field(default=None, repr=False)
    measured: np.ndarray | None = field(default=None, repr=False)

    @property
    def c_o(self) -> float:
        return self.correction.c_o

    @property
    def c_s(self) -> float:
        return self.correction.c_s

    @property
    def n_downweighted(self) -> int:
        """Pairs the robust fit down-weighted (Huber weight < 1); 0 for least squares."""
        return int(np.sum(self.weights < 1.0 - 1e-9))

    def to_yaml(self, path: str | Path) -> None:
        self.correction.to_yaml(
            path,
            fitted_on=self.fitted_on,
            n_points=int(self.n_points),
            r2=None if self.r2 is None else float(self.r2),
            rmse_before=float(self.rmse_before),
            rmse_after=float(self.rmse_after),
            robust=bool(self.robust),
        )

    def report(self) -> str:
        """A short human-readable report."""
        r2 = "n/a" if self.r2 is None else f"{self.r2:.4f}"
        loo = "n/a" if self.loo_rmse is None else f"{self.loo_rmse:.4f} m"
        lines = [
            f"linear correction D_c = c_o + c_s * D ({'Huber IRLS' if self.robust else 'least squares'},"
            f" {self.n_points} pairs{', ' + self.fitted_on if self.fitted_on else ''})",
            f"  c_o = {self.c_o:+.4f} m",
            f"  c_s = {self.c_s:+.4f}",
            f"  R^2 = {r2}",
            f"  RMSE before = {self.rmse_before:.4f} m   after = {self.rmse_after:.4f} m",
            f"  leave-one-out RMSE = {loo}",
        ]
        if self.robust:
            full = self.weights >= 1.0 - 1e-9
            lines.append(f"  down-weighted pairs (|residual| > {HUBER_K} sigma) = {self.n_downweighted}")
            if full.any() and self.predicted is not None:
                r = self.correction.apply(self.predicted[full]) - self.measured[full]
                lines.append(f"  RMSE after, full-weight pairs only = {float(np.sqrt(np.mean(r**2))):.4f} m")
        if self.c_s < 0:
            lines.append("  WARNING: c_s < 0, depth ordering is inverted")
        return "\n".join(lines)


def _as_1d(name: str, values) -> np.ndarray:
    if hasattr(values, "detach"):
        values = values.detach().cpu().numpy()
    arr = np.asarray(values, dtype=np.float64).reshape(-1)
    return arr


def _validate(predicted, measured) -> tuple[np.ndarray, np.ndarray]:
    x = _as_1d("predicted", predicted)
    y = _as_1d("measured", measured)
    if x.size == 0 or y.size == 0:
        raise ValueError("calibration needs at least 2 (predicted, measured) pairs, got none")
    if x.size != y.size:
        raise ValueError(f"length mismatch: {x.size} predicted vs {y.size} measured values")
    for name, arr in (("predicted", x), ("measured", y)):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise ValueError(f"{name} has {bad.size} non-finite value(s) (NaN/inf), first at index {bad[0]}")
        bad = np.flatnonzero((arr <= 0) | (arr > MAX_DISTANCE))
        if bad.size:
            raise ValueError(
                f"{name} has {bad.size} value(s) outside (0, {MAX_DISTANCE:g}] m (distances are positive "
                f"metres), first {arr[bad[0]]:g} at index {bad[0]}"
            )
    spread = float(np.ptp(x))
    if spread <= 1e-9 * max(1.0, float(np.abs(x).max())):  # equal up to rounding: the slope would be noise
        raise ValueError(
            f"degenerate calibration: need at least 2 distinct predicted values (spread {spread:.3g} m)"
        )
    return x, y


def _weighted_line(x: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """Weighted least-squares line y = a + b x; returns (a, b)."""
    sw = w.sum()
    mx = (w * x).sum() / sw
    my = (w * y).sum() / sw
    sxx = (w * (x - mx) ** 2).sum()
    if sxx <= 0:
        raise ValueError("degenerate calibration: the weighted predicted values have no spread")
    b = (w * (x - mx) * (y - my)).sum() / sxx
    return float(my - b * mx), float(b)


def _theil_sen(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    i, j = np.triu_indices(x.size, k=1)
    dx = x[j] - x[i]
    keep = dx != 0
    b = float(np.median((y[j] - y[i])[keep] / dx[keep]))
    a = float(np.median(y - b * x))
    return a, b


def _huber_irls(x: np.ndarray, y: np.ndarray, max_iter: int = 100, tol: float = 1e-10):
    a, b = _theil_sen(x, y)
    w = np.ones_like(x)
    for _ in range(max_iter):
        r = y - (a + b * x)
        scale = MAD_TO_SIGMA * np.median(np.abs(r - np.median(r)))
        if scale <= 1e-12:  # (almost) all points on one line: keep it
            w = np.where(np.abs(r) <= 1e-9 * max(1.0, np.abs(y).max()), 1.0, 0.0)
            if np.unique(x[w > 0]).size >= 2:
                a, b = _weighted_line(x, y, w)
            break
        u = np.abs(r) / (HUBER_K * scale)
        w = np.where(u <= 1.0, 1.0, 1.0 / np.maximum(u, 1e-12))
        a_new, b_new = _weighted_line(x, y, w)
        done = abs(a_new - a) + abs(b_new - b) < tol * (1.0 + abs(a) + abs(b))
        a, b = a_new, b_new
        if done:
            break
    return a, b, w


def _fit(x: np.ndarray, y: np.ndarray, robust: bool):
    if robust:
        return _huber_irls(x, y)
    a, b = _weighted_line(x, y, np.ones_like(x))
    return a, b, np.ones_like(x)


def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))


def _loo_rmse(x: np.ndarray, y: np.ndarray, robust: bool) -> float | None:
    if x.size < 3:
        return None
    errors = []
    for i in range(x.size):
        keep = np.arange(x.size) != i
        if np.unique(x[keep]).size < 2:
            return None
        a, b, _ = _fit(x[keep], y[keep], robust)
        errors.append(y[i] - (a + b * x[i]))
    return float(np.sqrt(np.mean(np.square(errors))))


def fit_linear_correction(
    predicted: Sequence[float], measured: Sequence[float], robust: bool = False, fitted_on: str | None = None
) -> CalibrationResult:
    """Fit D_c = c_o + c_s * D between raw network distances and measured distances (metres).

    Least squares by default (as the network's paper fits it); ``robust=True`` uses Huber IRLS from a Theil-Sen
    start (see the module docstring). R^2, RMSE after correction and the leave-one-out RMSE
    are over all pairs (outliers included). Warns :class:`DepthOrderingWarning` when c_s < 0.
    """
    x, y = _validate(predicted, measured)
    a, b, w = _fit(x, y, robust)
    corrected = a + b * x
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    ss_res = float(np.sum((y - corrected) ** 2))
    r2 = None if ss_tot == 0 else 1.0 - ss_res / ss_tot
    stats = {"c_o": a, "c_s": b, "r2": 0.0 if r2 is None else r2, "rmse": ss_res}
    bad = [k for k, v in stats.items() if not math.isfinite(v)]
    if bad:
        raise ValueError(f"the fit is not finite ({', '.join(bad)}): check the pairs' units and values")
    if b < 0:
        warnings.warn(
            f"fitted c_s = {b:.4f} < 0: depth ordering is inverted (larger network output = closer)",
            DepthOrderingWarning,
            stacklevel=2,
        )
    return CalibrationResult(
        correction=LinearCorrection(a, b),
        n_points=int(x.size),
        r2=r2,
        rmse_before=_rmse(x, y),
        rmse_after=_rmse(corrected, y),
        loo_rmse=_loo_rmse(x, y, robust),
        robust=robust,
        weights=w,
        fitted_on=fitted_on,
        predicted=x,
        measured=y,
    )


def read_pairs_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read ``predicted,measured`` pairs (metres, header required, extra columns ignored)."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except OSError as exc:
        raise ValueError(f"{path}: cannot open ({exc.strerror})") from exc
    except UnicodeDecodeError as exc:
        raise ValueError(
            f"{path}: not UTF-8 text ({exc.reason}); expected a csv 'predicted,measured'"
        ) from None
    if "\x00" in text:
        raise ValueError(
            f"{path}: not a text csv (NUL bytes: UTF-16 or binary?); expected 'predicted,measured'"
        )
    with io.StringIO(text, newline="") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None:
            raise ValueError(f"{path}: empty file, expected a header 'predicted,measured'")
        names = [h.strip().lower() for h in header]
        for need in ("predicted", "measured"):
            if need not in names:
                raise ValueError(
                    f"{path}:1: header must name columns 'predicted' and 'measured', got {header}"
                )
        ip, im = names.index("predicted"), names.index("measured")
        predicted, measured = [], []
        for row in reader:
            line = reader.line_num
            if not row or all(not cell.strip() for cell in row):
                continue
            if len(row) <= max(ip, im):
                raise ValueError(f"{path}:{line}: expected {len(names)} columns, got {len(row)}: {row}")
            pair = []
            for col, idx in (("predicted", ip), ("measured", im)):
                cell = row[idx].strip()
                try:
                    value = float(cell)
                except ValueError:
                    raise ValueError(f"{path}:{line}: column '{col}' is not a number: {cell!r}") from None
                if not math.isfinite(value):
                    raise ValueError(f"{path}:{line}: column '{col}' is not finite: {cell!r}")
                if not 0 < value <= MAX_DISTANCE:
                    raise ValueError(
                        f"{path}:{line}: column '{col}' = {cell} is not a distance in (0, {MAX_DISTANCE:g}] m"
                    )
                pair.append(value)
            predicted.append(pair[0])
            measured.append(pair[1])
    if not predicted:
        raise ValueError(f"{path}: no data rows after the header")
    return np.asarray(predicted), np.asarray(measured)


PROG = "depthnet calibrate"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    fit = sub.add_parser("fit", help="fit c_o, c_s from a csv of predicted,measured pairs (metres)")
    fit.add_argument("--pairs", required=True, help="csv with header 'predicted,measured'")
    fit.add_argument("--robust", action="store_true", help="Huber IRLS instead of least squares")
    fit.add_argument("--out", help="write the calibration YAML here (and the log next to it)")
    fit.add_argument(
        "--plot", help="draw the fit here (PNG and PDF, the suffix is ignored; needs matplotlib)"
    )
    preset = sub.add_parser("preset", help="write a named preset")
    preset.add_argument("name", choices=sorted(PRESETS))
    preset.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    try:
        if args.out:  # before any work: an unwritable --out (or its log) is exit 2
            output_path(args.out, "--out")
            output_path(Path(args.out).with_suffix(".log"), "--out (its log)")
    except ConfigError as exc:
        print(error_line(PROG, exc), file=sys.stderr)
        return 2
    log_file = Path(args.out).with_suffix(".log") if args.out else None
    existed = log_file is not None and log_file.exists()
    with logging_to(log_file):
        rc = _run(args)
    if rc and log_file is not None and not existed:  # a refused run leaves nothing behind
        log_file.unlink(missing_ok=True)
    return rc


def _run(args: argparse.Namespace) -> int:
    if args.command == "preset":
        fitted_on = "the network's paper (its room and camera)" if args.name == "paper" else "preset"
        c = PRESETS[args.name]
        if not _write(lambda: c.to_yaml(args.out, fitted_on=fitted_on), args.out):
            return 2
        log.info("wrote preset '%s' (c_o = %s, c_s = %s) to %s", args.name, c.c_o, c.c_s, args.out)
        if c.slope_warning(args.out):
            log.warning("warning: %s", c.slope_warning(args.out))
        return 0

    try:
        predicted, measured = read_pairs_csv(args.pairs)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DepthOrderingWarning)  # the report says it
            result = fit_linear_correction(predicted, measured, robust=args.robust, fitted_on=str(args.pairs))
    except ValueError as exc:
        log.error("%s", error_line(PROG, exc))
        return 2
    log.info("%s", result.report())
    if args.out:
        if not _write(lambda: result.to_yaml(args.out), args.out):
            return 2
        log.info("wrote %s", args.out)
    if args.plot:
        try:
            written = plots.save_figure(plots.calibration_figure(result), args.plot)
        except plots.PlotsUnavailableError as exc:
            log.error("%s", error_line(PROG, f"--plot: {exc}"))
            return 2
        log.info("wrote %s", ", ".join(map(str, written)))
    return 0


def _write(write, path) -> bool:
    """Run `write`; an OSError is logged naming `path` (False)."""
    try:
        write()
    except OSError as exc:
        log.error("%s", error_line(PROG, f"cannot write {path}: {exc.strerror or exc}"))
        return False
    return True


if __name__ == "__main__":
    sys.exit(main())
