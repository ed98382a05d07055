"""bench/tracker.py at a tiny size: a row per box count and cue, the CPU printed, the JSON written."""

from __future__ import annotations

import json

from bench_utils import load_bench


def test_tracker_bench_rows_and_json(tmp_path, capsys):
    bench = load_bench("tracker")
    assert len(bench.scene(4, 10)) == 10 and all(len(f) <= 4 for f in bench.scene(4, 10))
    out = tmp_path / "t.json"
    assert bench.main(["--boxes", "1", "3", "--frames", "8", "--runs", "1", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "CPU:" in printed and "cpu: " in printed and "class " in printed
    doc = json.loads(out.read_text())
    assert doc["cpu_features"]["class_label"]  # the CPU's features, as every bench JSON records them
    rows = doc["rows"]
    assert [(r["boxes"], r["appearance"]) for r in rows] == [(1, False), (1, True), (3, False), (3, True)]
    assert all(r["ms_per_frame"] > 0 and r["ms_p99"] >= 0 for r in rows)
