"""bench/barriers.py at a tiny size: a row per barrier count, both solvers agreeing, the JSON written."""

import json

from bench_utils import load_bench


def test_barrier_bench_rows_and_json(tmp_path, capsys):
    bench = load_bench("barriers")
    out = tmp_path / "b.json"
    assert bench.main(["--barriers", "4", "40", "--cases", "3", "--rounds", "1", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert text.startswith("CPU: ") and "active set ms" in text
    doc = json.loads(out.read_text())
    assert doc["cpu_features"]["class_label"] and "cpu: " in text
    rows = doc["rows"]
    assert [r["barriers"] for r in rows] == [4, 40] and all(r["agree"] for r in rows)
    assert all(r["active_set_ms"] > 0 and r["exhaustive_ms"] > 0 for r in rows)
