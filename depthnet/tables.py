"""Comparison tables: published NYU numbers next to our evaluated runs.

Published rows are Table 1 of [Part 2] (NYU Depth V2, Eigen crop, 654 test
images, depth 1e-3..10 m); BTS's sq rel, RMSE log and SILog come from the BTS README (PyTorch
version). SILog follows the BTS convention, 100 * sqrt(mean e^2 - mean(e)^2).

An evaluated row is the ``results.json`` an evaluator writes::

    {"name": str, "params": int,
     "metrics": {"abs_rel", "sq_rel", "rmse", "rmse_log", "log10", "silog", "d1", "d2", "d3"},
     "protocol": {"dataset", "num_images", "skipped", "crop", "min_depth", "max_depth",
                  "tta", "checkpoint"}}

Every rendering states the protocol under the table and says when rows differ in it:
``table.md`` below the table, ``table.tex`` (booktabs rules; the document loads the booktabs
package) in the caption, and for ``table.csv`` the sidecar ``table_notes.txt``: the CSV holds one
header line and the data rows only, missing values as empty cells, so ``pandas.read_csv`` gives
numeric metric columns. The published rows are NYU's: by default a table carries them only when an
evaluated row was scored on NYU Depth V2 (``include_published="auto"``).

CLI::

    python -m depthnet.tables RUN1/results.json RUN2/results.json --out DIR [--published | --no-published]
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from depthnet.camera import MAX_DEPTH, MIN_DEPTH
from depthnet.errors import error_line

# (key, header, format); params are shown in millions.
COLUMNS = (
    ("params", "params (M)", ".1f"),
    ("rmse", "RMSE", ".3f"),
    ("abs_rel", "abs rel", ".3f"),
    ("sq_rel", "sq rel", ".3f"),
    ("rmse_log", "RMSE log", ".3f"),
    ("log10", "log10", ".3f"),
    ("silog", "SILog", ".3f"),
    ("d1", "d1", ".3f"),
    ("d2", "d2", ".3f"),
    ("d3", "d3", ".3f"),
)
METRIC_KEYS = tuple(k for k, _, _ in COLUMNS if k != "params")
LATEX_HEADERS = {"d1": r"$\delta_1$", "d2": r"$\delta_2$", "d3": r"$\delta_3$", "log10": r"log$_{10}$"}

# Protocol keys that must agree for numbers to be comparable (checkpoint/skipped are per run).
COMPARED_KEYS = ("dataset", "num_images", "crop", "min_depth", "max_depth", "tta")

#: where the published rows come from (full reference: docs/references.md)
PAPER_TABLE = (
    "Table 1 of Indoor Pedestrian-Following System by a Drone with Edge Computing and Neural Networks: Part 2"
)

NYU_EIGEN_PROTOCOL = {
    "dataset": "NYU Depth V2 (Eigen test split)",
    "num_images": 654,
    "skipped": 0,
    "crop": "eigen",
    "min_depth": MIN_DEPTH,
    "max_depth": MAX_DEPTH,
    "tta": None,  # not stated by the network's paper
    "checkpoint": None,
}


def _published(name: str, params: int, reference: str, tta=None, **metrics) -> dict:
    full = {k: None for k in METRIC_KEYS}
    full.update(metrics)
    return {
        "name": name,
        "params": params,
        "metrics": full,
        "protocol": dict(NYU_EIGEN_PROTOCOL, tta=tta),
        "source": "published",
        "reference": reference,
    }


PUBLISHED = (
    _published(
        "AdaBins",
        78_000_000,
        PAPER_TABLE,
        tta="flip",  # AdaBins' evaluate.py averages the prediction with the flipped image's
        rmse=0.364,
        abs_rel=0.103,
        log10=0.044,
        d1=0.903,
        d2=0.984,
        d3=0.997,
    ),
    _published(
        "BTS (DenseNet-161)",
        47_000_000,
        f"{PAPER_TABLE} (d1-d3, abs rel, RMSE, log10; d3 0.995 as that table prints it, BTS README: 0.994); "
        "BTS README, PyTorch DenseNet-161 row (sq rel, RMSE log, SILog)",
        tta=False,  # BTS's bts_test.py predicts each test image once: no test-time augmentation
        rmse=0.392,
        abs_rel=0.110,
        log10=0.047,
        d1=0.885,
        d2=0.978,
        d3=0.995,
        sq_rel=0.066,
        rmse_log=0.142,
        silog=11.533,
    ),
    _published(
        "GLPDepth",
        62_000_000,
        PAPER_TABLE,
        tta=False,
        rmse=0.344,
        abs_rel=0.098,
        log10=0.042,
        d1=0.915,
        d2=0.988,
        d3=0.997,
    ),
    _published(
        "paper (MiT-B4 + ASPP + SimpleGate)",
        67_000_000,
        PAPER_TABLE,
        rmse=0.340,
        abs_rel=0.095,
        log10=0.040,
        d1=0.917,
        d2=0.988,
        d3=0.997,
    ),
)


@dataclass
class Table:
    rows: list[dict]
    protocol: dict
    notes: list[str] = field(default_factory=list)

    def cells(self, row: dict, missing: str = "-") -> list[str]:
        return [_format(row, key, spec, missing) for key, _, spec in COLUMNS]


def _format(row: Mapping, key: str, spec: str, missing: str = "-") -> str:
    value = row.get("params") if key == "params" else (row.get("metrics") or {}).get(key)
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return missing
    if key == "params":
        value = value / 1e6
    return format(float(value), spec)


def _tta_name(tta) -> str | None:
    """False / "none" / "off" -> "none"; True / "hflip" -> "flip"; None stays unknown."""
    if tta is None:
        return None
    if tta is False or str(tta).strip().lower() in ("none", "off", "no", "false", ""):
        return "none"
    if tta is True or str(tta).strip().lower() in ("flip", "hflip", "true"):
        return "flip"
    return str(tta)


def _fmt_depth(v) -> str:
    return "?" if v is None else f"{float(v):g}"


def describe_protocol(protocol: Mapping[str, Any]) -> str:
    """One line: dataset, images (skipped), crop, depth range, TTA."""
    p = dict(protocol or {})
    parts = [str(p.get("dataset") or "dataset ?")]
    n = p.get("num_images")
    if n is not None:
        skipped = p.get("skipped")
        parts.append(f"{n} images" + (f" ({skipped} skipped)" if skipped else ""))
    parts.append(f"crop: {p.get('crop') or 'none'}")
    parts.append(f"depth {_fmt_depth(p.get('min_depth'))}..{_fmt_depth(p.get('max_depth'))} m")
    tta = _tta_name(p.get("tta"))
    parts.append("TTA: " + ("not stated" if tta is None else tta))
    return ", ".join(parts)


def _normalise(row: Mapping, default_name: str = "run") -> dict:
    metrics = dict(row.get("metrics") or {})
    return {
        "name": str(row.get("name") or default_name),
        "params": row.get("params"),
        "metrics": {k: metrics.get(k) for k in METRIC_KEYS},
        "protocol": dict(row.get("protocol") or {}),
        "source": row.get("source", "evaluated"),
        "reference": row.get("reference"),
    }


def _differences(row_protocol: Mapping, protocol: Mapping) -> list[str]:
    diffs = []
    for key in COMPARED_KEYS:
        a, b = row_protocol.get(key), protocol.get(key)
        if key == "tta":
            a, b = _tta_name(a), _tta_name(b)
        if a is None or b is None:  # not stated: cannot tell
            continue
        if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
            same = math.isclose(float(a), float(b), rel_tol=1e-9)
        else:
            same = str(a) == str(b)
        if not same:
            diffs.append(f"{key}={a}")
    return diffs


def build_table(rows: Sequence[Mapping], protocol: Mapping | None = None) -> Table:
    """Normalise rows (``source`` defaults to "evaluated") and work out the table's protocol.

    ``protocol`` defaults to the first evaluated row's (else the first row's). Rows whose
    compared protocol fields (dataset, images, crop, depth range, TTA) differ are listed in
    ``notes``; so are the evaluated rows' checkpoints and skipped images.
    """
    norm = [_normalise(r, f"run{i + 1}") for i, r in enumerate(rows)]
    if protocol is None:
        evaluated = [r for r in norm if r["source"] != "published"]
        protocol = (evaluated or norm or [{"protocol": {}}])[0]["protocol"]
    protocol = dict(protocol)
    notes = []
    for r in norm:
        diffs = _differences(r["protocol"], protocol)
        if diffs:
            notes.append(f"protocol differs for {r['name']}: " + ", ".join(diffs))
    for r in norm:
        if r["source"] != "published":
            extra = []
            if r["protocol"].get("checkpoint"):
                extra.append(f"checkpoint {r['protocol']['checkpoint']}")
            if r["protocol"].get("skipped"):
                extra.append(f"{r['protocol']['skipped']} images skipped")
            if extra:
                notes.append(f"{r['name']}: " + ", ".join(extra))
    if any(r["source"] == "published" for r in norm):
        notes.append(
            f"published rows: {PAPER_TABLE} (BTS sq rel, RMSE log, SILog: BTS README; BTS d3 0.995 as "
            "that table prints it, BTS README: 0.994); '-' (an empty cell in table.csv) = not reported"
        )
    notes.append("SILog: 100 * sqrt(mean e^2 - mean(e)^2), e = ln pred - ln gt (BTS convention)")
    return Table(rows=norm, protocol=protocol, notes=notes)


def _protocol_lines(table: Table) -> list[str]:
    return [f"Protocol: {describe_protocol(table.protocol)}"] + table.notes


def to_markdown(table: Table) -> str:
    headers = ["model", "source"] + [h for _, h, _ in COLUMNS]
    out = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for r in table.rows:
        out.append(
            "| " + " | ".join([_md_escape(r["name"]), _md_escape(r["source"])] + table.cells(r)) + " |"
        )
    out.append("")
    out += [f"{line}  " for line in _protocol_lines(table)]
    return "\n".join(out) + "\n"


def to_csv(table: Table) -> str:
    """A header line, then one row per model with a per-row ``protocol`` column; missing values
    are empty cells, and nothing else is in the file (the notes: `csv_notes`)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    keys = ["params_M" if k == "params" else k for k, _, _ in COLUMNS]
    writer.writerow(["model", "source"] + keys + ["protocol"])
    for r in table.rows:
        writer.writerow(
            [r["name"], r["source"]] + table.cells(r, missing="") + [describe_protocol(r["protocol"])]
        )
    return buf.getvalue()


def csv_notes(table: Table) -> str:
    """The protocol and notes of the table, one per line: ``table_notes.txt`` next to ``table.csv``."""
    return "\n".join(_protocol_lines(table)) + "\n"


def _md_escape(text) -> str:
    """A name inside a markdown table cell: a ``|`` would end the cell."""
    return str(text).replace("|", r"\|")


def _latex_escape(text: str) -> str:
    repl = {
        "\\": r"\textbackslash{}",
        "&": r"\&",
        "%": r"\%",
        "$": r"\$",
        "#": r"\#",
        "_": r"\_",
        "{": r"\{",
        "}": r"\}",
        "~": r"\textasciitilde{}",
        "^": r"\textasciicircum{}",
    }
    return "".join(repl.get(c, c) for c in text)


def to_latex(table: Table) -> str:
    headers = ["model", "source"] + [LATEX_HEADERS.get(k, _latex_escape(h)) for k, h, _ in COLUMNS]
    out = [
        r"% needs \usepackage{booktabs}",
        r"\begin{table}[t]",
        r"\centering",
        r"\begin{tabular}{ll" + "r" * len(COLUMNS) + "}",
        r"\toprule",
        " & ".join(headers) + r" \\",
        r"\midrule",
    ]
    for r in table.rows:
        out.append(
            " & ".join([_latex_escape(r["name"]), _latex_escape(str(r["source"]))] + table.cells(r)) + r" \\"
        )
    out += [r"\bottomrule", r"\end{tabular}"]
    caption = " ".join(_latex_escape(line.rstrip(".")) + "." for line in _protocol_lines(table))
    out += [r"\caption{" + caption + "}", r"\end{table}"]
    return "\n".join(out) + "\n"


def scored_on_nyu(rows: Sequence[Mapping]) -> bool:
    """Whether a row was scored on NYU Depth V2 (its protocol's dataset, `protocol_dataset`'s
    words): the published rows are comparable only then."""
    return any(str((r.get("protocol") or {}).get("dataset") or "").startswith("NYU Depth V2") for r in rows)


def write_tables(
    rows: Sequence[Mapping],
    out_dir: str | Path,
    include_published: bool | str | None = "auto",
    protocol: Mapping | None = None,
) -> Table:
    """Write ``table.md``, ``table.csv`` (+ ``table_notes.txt``) and ``table.tex`` to ``out_dir``;
    returns the table. ``include_published``: True / False, or "auto" (None): only when a row
    was scored on NYU Depth V2 (`scored_on_nyu`), so a synthetic-data table has no NYU rows."""
    if include_published is None or include_published == "auto":
        include_published = scored_on_nyu(rows)
    elif not isinstance(include_published, bool):
        raise ValueError(f"include_published must be true, false or auto, got {include_published!r}")
    all_rows = (list(PUBLISHED) if include_published else []) + list(rows)
    table = build_table(all_rows, protocol)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(to_markdown(table))
    (out / "table.csv").write_text(to_csv(table))
    (out / "table_notes.txt").write_text(csv_notes(table))
    (out / "table.tex").write_text(to_latex(table))
    return table


def load_results(path: str | Path) -> dict:
    """Read one evaluator ``results.json``; a missing name becomes the run folder's name."""
    path = Path(path)
    try:
        row = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read results ({exc})") from exc
    if not isinstance(row, dict) or not isinstance(row.get("metrics"), dict):
        raise ValueError(f"{path}: expected an object with a 'metrics' mapping")
    row.setdefault("name", path.parent.name or path.stem)
    return row


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="depthnet tables",
        description="Build one comparison table from several results.json files.",
    )
    parser.add_argument("results", nargs="+", help="results.json files written by the evaluator")
    parser.add_argument("--out", required=True, help="folder for table.md, table.csv, table.tex")
    parser.add_argument(
        "--published",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="add (--published) or leave out (--no-published) the published NYU rows "
        "(default: only when a run was scored on NYU Depth V2)",
    )
    args = parser.parse_args(argv)
    try:
        rows = [load_results(p) for p in args.results]
    except ValueError as exc:
        print(error_line("depthnet tables", exc), file=sys.stderr)
        return 2
    table = write_tables(rows, args.out, include_published=args.published)
    print(to_markdown(table))
    print(f"wrote {Path(args.out) / 'table.md'}, table.csv (notes: table_notes.txt), table.tex")
    return 0


if __name__ == "__main__":
    sys.exit(main())
