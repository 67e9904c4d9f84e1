"""The Table 2 command: its figure from run directories, and end to end (slow: it
compiles five learners)."""

import json

import pytest


@pytest.mark.slow
def test_table2_smoke_produces_every_row(tmp_path):
    from mjx_pursuit.runs.table2 import rows, run_table2

    doc = run_table2("smoke", 1, tmp_path / "t2", progress=False)
    assert list(doc["rows"]) == rows()
    for method in rows():
        row = doc["rows"][method]
        assert 0.0 <= row["success_rate"][0] <= 1.0
        assert (tmp_path / "t2" / method / "summary.json").exists()
    text = (tmp_path / "t2" / "table2.md").read_text()
    for name in ["APF", "improved APF (slots, vortex)", "MADDPG", "QMIX", "MAPPO", "APF + MAPPO", "BCTD + MAPPO",
                 "BCTD (improved APF) + MAPPO"]:
        assert f"| {name} |" in text
    assert json.loads((tmp_path / "t2" / "table2.json").read_text())["paper"]["qmix"][0] == "0.72 ± 0.15"
    assert (tmp_path / "t2" / "curves.png").stat().st_size > 10_000


def test_curves_figure_reads_every_seed_of_every_method(tmp_path):
    from mjx_pursuit.runs.config import PRESETS
    from mjx_pursuit.runs.records import to_json
    from mjx_pursuit.runs.table2 import plot_all

    base = PRESETS["smoke"].replace(seeds=2)
    for method in ("mappo", "bctd_mappo"):
        for s in (0, 1):
            d = tmp_path / method / f"seed_{s}"
            d.mkdir(parents=True)
            rows = [{"env_steps": 1000 * k, "wall_s": 2.0 * k, "success_rate": 0.1 * k + s, "reward": k}
                    for k in range(4)]
            (d / "metrics.jsonl").write_text("".join(to_json(r) + "\n" for r in rows))
    assert plot_all(tmp_path, ["mappo", "bctd_mappo"], base).stat().st_size > 10_000
