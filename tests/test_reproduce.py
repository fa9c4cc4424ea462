"""The paper-reproduction report: tables next to the paper's, self-contained HTML."""

import re

import numpy as np

from fdigym.benchmarks.cli import main
from fdigym.benchmarks.reproduce import TABLE_6_2, TABLE_6_3, bias_table, table_6_1, table_6_4


def test_table_6_1_within_1_5_degrees():
    for row in table_6_1():
        np.testing.assert_allclose(row["fdigym"], row["paper"], atol=1.5)


def test_tables_6_2_and_6_3_sensor_and_actuator_rows():
    for magnitude, paper in ((-0.05, TABLE_6_2), (-0.10, TABLE_6_3)):
        for row in bias_table(magnitude, 9.0, paper):
            if row["row"] in ("WF36", "STP48", "N2", "N25", "PS3"):
                np.testing.assert_allclose(row["fdigym"], row["paper"], atol=2.0)
                assert 0.5 < row["fdigym_magnitude"] / row["paper_magnitude"] < 2.0
            if row["row"] == "NO FAILURE":
                assert row["fdigym_magnitude"] < 1e-4


def test_table_6_4_within_8_degrees():
    for row in table_6_4():
        assert abs(row["fdigym"][0] - row["paper"][0]) <= 8.0


def test_reproduce_all_writes_markdown_html_and_figures(tmp_path, capsys):
    assert main(["reproduce", "all", "--out", str(tmp_path)]) == 0
    names = {p.name for p in tmp_path.iterdir()}
    assert {f"fig_6_{k}.png" for k in range(1, 7)} <= names
    md = (tmp_path / "reproduce.md").read_text()
    for k in range(1, 6):
        assert f"Table 6.{k}" in md
    page = (tmp_path / "reproduce.html").read_text()
    sources = re.findall(r"(?:src|href)=['\"]([^'\"]+)", page)
    assert len(sources) == 6 and all(s.startswith("data:image/png;base64,") for s in sources)
    assert page.count("<table>") == 5


def test_reproduce_json_matches_the_markdown_tables(tmp_path):
    import json

    assert main(["reproduce", "tables", "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "reproduce.json").read_text())
    md = (tmp_path / "reproduce.md").read_text()
    assert len(data["tables"]) == 5
    for title, table in data["tables"].items():
        assert title in md
        for row in table["rows"]:
            if row["fdigym"] is None:
                continue
            for paper, ours, diff in zip(
                row["paper"], row["fdigym"], row["difference"], strict=True
            ):
                assert diff == ours - paper
                assert f"{paper:.1f} / {ours:.1f} ({diff:+.1f})" in md
