"""The leaderboard pages in a real browser: headless Chromium through Playwright."""

import pytest

from fdigym.benchmarks.board import write_board
from fdigym.benchmarks.browser import chromium_path, open_page, screenshot
from fdigym.benchmarks.harness import run_suite
from fdigym.benchmarks.report import write_report
from fdigym.benchmarks.suites import Suite

pytest.importorskip("playwright")
if chromium_path() is None:  # .ci/run and `make test` install Debian's chromium
    pytest.skip("no chromium on PATH: install Debian's chromium package", allow_module_level=True)


def small_suite(name):
    faults = [
        {"component": c, "shape": "bias", "magnitude": m, "onset": 1.0}
        for c, m in (("PS3", -0.1), ("N2", 0.05), ("WF36", -0.08))
    ]
    episodes = [
        {"seed": k, "options": {"operating_point": 9.0, "faults": [f]}}
        for k, f in enumerate(faults)
    ]
    episodes.append({"seed": 9, "options": {"operating_point": 9.0, "faults": []}})
    return Suite(name, {"episode_seconds": 4.0}, episodes)


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    out = tmp_path_factory.mktemp("reports")
    specs = ["gps-direction", "fica", "_plugin_isolators:AlwaysWatch", "_plugin_isolators:Raises"]
    per_suite, pages = {}, {}
    for name in ("first", "second"):
        folder = out / name
        results = run_suite(
            small_suite(name), specs, folder, progress_bar=False, log=lambda _: None
        )
        write_report(results, folder, small_suite(name).episodes)
        per_suite[name], pages[name] = results, name
    write_board(per_suite, out, pages)
    return out


def column(page, table, index):
    return page.eval_on_selector_all(
        f"#{table} tbody tr", f"rows => rows.map(r => r.cells[{index}].textContent)"
    )


def test_the_suite_page_sorts_and_stays_offline(reports, tmp_path):
    with open_page(reports / "first" / "leaderboard.html") as visit:
        page = visit.page
        heads = page.eval_on_selector_all(
            "#leaderboard thead th", "hs => hs.map(h => h.textContent)"
        )
        isolator = heads.index("isolator")
        page.click(f"#leaderboard thead th:nth-child({isolator + 1})")
        names = column(page, "leaderboard", isolator)
        assert names == sorted(names) and len(names) == 3
        page.click(f"#leaderboard thead th:nth-child({isolator + 1})")
        assert column(page, "leaderboard", isolator) == sorted(names, reverse=True)
        score = heads.index("score")
        page.click(f"#leaderboard thead th:nth-child({score + 1})")
        values = [float(v) for v in column(page, "leaderboard", score)]
        assert values == sorted(values)
        assert "failed" in page.inner_text("#leaderboard tfoot")
        assert page.locator("figure img").count() >= 5
        assert all(page.eval_on_selector_all("figure img", "xs => xs.map(x => x.naturalWidth > 0)"))
        page.screenshot(path=str(tmp_path / "suite.png"), full_page=True)
    assert visit.console_errors == []
    offline = [u for u in visit.requests if not u.startswith(("file:", "data:"))]
    assert offline == []
    assert (tmp_path / "suite.png").stat().st_size > 10_000


def test_the_board_page_sorts_and_links_the_suites(reports, tmp_path):
    with open_page(reports / "leaderboard.html") as visit:
        page = visit.page
        page.click("#board thead th:nth-child(5)")  # worst score, ascending
        worst = [float(v) for v in column(page, "board", 4)]
        assert worst == sorted(worst)
        links = page.eval_on_selector_all("a", "xs => xs.map(x => x.getAttribute('href'))")
        assert links == ["first/leaderboard.html", "second/leaderboard.html"]
    assert visit.console_errors == []
    screenshot(reports / "leaderboard.html", tmp_path / "board.png")
    assert (tmp_path / "board.png").stat().st_size > 5_000


def test_the_shipped_board_fits_1280_pixels(tmp_path):
    import gzip
    import json
    from pathlib import Path

    from fdigym.benchmarks.suites import BOARD_SUITES

    shipped = Path(__file__).resolve().parents[1] / "benchmarks" / "shipped"
    per_suite = {
        s: json.loads(gzip.decompress((shipped / f"{s.replace('/', '-')}.json.gz").read_bytes()))
        for s in BOARD_SUITES
    }
    write_board(per_suite, tmp_path, {s: s.replace("/", "-") for s in BOARD_SUITES})
    with open_page(tmp_path / "leaderboard.html", width=1280) as visit:
        page = visit.page
        assert page.evaluate("document.documentElement.scrollWidth") <= 1280
        assert page.locator("#board tbody tr").count() >= 19
        page.click("details summary")  # what each entry is, behind a click
        assert "glr-bank" in page.inner_text("details")
        page.screenshot(path=str(tmp_path / "board.png"))
    assert visit.console_errors == []
    assert (tmp_path / "board.png").stat().st_size > 20_000
