"""The Table 2 command end to end (slow: it compiles five learners)."""

import json

import pytest


@pytest.mark.slow
def test_table2_smoke_produces_every_row(tmp_path):
    from mjx_pursuit.runs.table2 import ROWS, run_table2

    doc = run_table2("smoke", 1, tmp_path / "t2", progress=False)
    assert list(doc["rows"]) == ROWS
    for method in ROWS:
        row = doc["rows"][method]
        assert 0.0 <= row["success_rate"][0] <= 1.0
        assert (tmp_path / "t2" / method / "summary.json").exists()
    text = (tmp_path / "t2" / "table2.md").read_text()
    for name in ["APF", "MADDPG", "QMIX", "MAPPO", "APF + MAPPO", "BCTD + MAPPO"]:
        assert f"| {name} |" in text
    assert json.loads((tmp_path / "t2" / "table2.json").read_text())["paper"]["qmix"][0] == "0.72 ± 0.15"
    assert (tmp_path / "t2" / "curves.png").stat().st_size > 10_000
