"""The leaderboard page: its HTML from the JSON alone, then the page in headless Chromium.

The browser half drives Debian's Chromium through Selenium. Without a browser it is
skipped, unless ``CABLE_BENCH_REQUIRE_BROWSER`` is set (``.ci/run`` sets it): then a
missing browser is a failure, so CI cannot pass by skipping it.
"""

from __future__ import annotations

import copy
import importlib.util
import json
import math
import os
import re
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest

from cable_env.bench.reporting import write_leaderboard_views
from cable_env.bench.scoring import TRACKS
from cable_env.bench.webpage import leaderboard_page

ROOT = Path(__file__).resolve().parent.parent
BOARD = ROOT / "leaderboard"
_spec = importlib.util.spec_from_file_location(
    "leaderboard_screenshot", ROOT / "scripts" / "leaderboard_screenshot.py"
)
screenshot = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(screenshot)
_spec = importlib.util.spec_from_file_location(
    "render_leaderboard", ROOT / "scripts" / "render_leaderboard.py"
)
render = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(render)


@pytest.fixture(scope="module")
def doc() -> dict:
    return json.loads((BOARD / "leaderboard.json").read_text(encoding="utf-8"))


class Tables(HTMLParser):
    """Each table's rows: ``{data-table: [(data-name, [(text, data-value), ...]), ...]}``."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: dict[str, list] = {}
        self.headers: dict[str, list[str]] = {}
        self.images: list[str] = []
        self.scripts: list[dict] = []
        self._table = self._row = self._cell = None
        self._in_head = False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table" and "data-table" in a:
            self._table = a["data-table"]
            self.tables[self._table], self.headers[self._table] = [], []
        elif tag == "thead":
            self._in_head = True
        elif tag == "th" and self._table and self._in_head:
            self._cell = ["", None]
        elif tag == "tr" and self._table and "data-name" in a:
            self._row = (a["data-name"], [])
        elif tag == "td" and self._row is not None:
            self._cell = ["", a.get("data-value")]
        elif tag == "img":
            self.images.append(a.get("src", ""))
        elif tag == "script":
            self.scripts.append(a)

    def handle_data(self, data):
        if self._cell is not None:
            self._cell[0] += data

    def handle_endtag(self, tag):
        if tag == "th" and self._cell is not None and self._in_head:
            self.headers[self._table].append(self._cell[0])
            self._cell = None
        elif tag == "thead":
            self._in_head = False
        elif tag == "td" and self._cell is not None and self._row is not None:
            self._row[1].append(tuple(self._cell))
            self._cell = None
        elif tag == "tr" and self._row is not None:
            self.tables[self._table].append(self._row)
            self._row = None
        elif tag == "table":
            self._table = None


def parse(page: str) -> Tables:
    tables = Tables()
    tables.feed(page)
    return tables


def present_tracks(doc: dict) -> list:
    return [t for t in TRACKS if any(e["track"] == t.name for e in doc["scenarios"].values())]


# ------------------------------------------------------------------ the HTML
def test_every_policy_has_a_row_in_every_track_table(doc):
    tables = parse(leaderboard_page(doc)).tables
    for track in present_tracks(doc):
        names = [name for name, _ in tables[track.name]]
        assert names == doc["ranking"][track.name]
        assert sorted(names) == sorted(doc["policies"])
    assert [name for name, _ in tables["audit"]] == list(doc["scenarios"])


def test_cells_hold_the_json_values(doc):
    tables = parse(leaderboard_page(doc))
    for track in present_tracks(doc):
        heads = tables.headers[track.name]
        for name, cells in tables.tables[track.name]:
            entry = doc["policies"][name]["tracks"][track.name]
            assert cells[0][1] == (None if entry["rank"] is None else repr(float(entry["rank"])))
            width = len(track.headlines)
            for h, (text, value) in zip(track.headlines, cells[2 : 2 + width], strict=True):
                assert h.label in heads[2 + track.headlines.index(h)]
                x = entry[h.key]
                if x is None:
                    assert value is None and text == "—"
                else:
                    assert float(value) == h.scale * x  # the value sorted by is the JSON's
                    assert text.startswith(format(h.scale * x, h.fmt))
            # The stress track: then each ladder's tolerance, in the JSON's ladder order.
            ladders = list(doc.get("ladders") or {}) if track.name == "stress" else []
            assert heads[2 + width :] == [f"tolerance: {n}" for n in ladders]
            for n, (_, value) in zip(ladders, cells[2 + width :], strict=True):
                tol = entry["ladders"][n]["tolerance"]
                assert (value is None) if tol is None else float(value) == tol
    rmse = tables.tables["rmse_m"]
    for name, cells in rmse:
        per = doc["policies"][name]["per_scenario"]
        assert [float(v) for _, v in cells[1:]] == [
            1000.0 * per[s]["rmse_m"]["mean"] for s in doc["scenarios"]
        ]


def _rename(doc: dict, policy: str, new_policy: str, scenario: str, new_scenario: str) -> dict:
    out = copy.deepcopy(doc)
    out["policies"] = {(new_policy if p == policy else p): e for p, e in out["policies"].items()}
    out["ranking"] = {t: [new_policy if p == policy else p for p in r]
                      for t, r in out["ranking"].items()}  # fmt: skip
    out["scenarios"] = {
        (new_scenario if s == scenario else s): e for s, e in out["scenarios"].items()
    }
    for entry in out["policies"].values():
        entry["per_scenario"] = {
            (new_scenario if s == scenario else s): v for s, v in entry["per_scenario"].items()
        }
    return out


def test_names_from_files_are_escaped(doc):
    evil_policy = '<script>alert("p")</script>'
    evil_scenario = '"><img src=x onerror=alert(1)>'
    page = leaderboard_page(_rename(doc, "pd", evil_policy, "paper", evil_scenario))
    assert "<script>alert" not in page and "<img src=x" not in page
    assert "&lt;script&gt;alert(&quot;p&quot;)&lt;/script&gt;" in page
    assert "&quot;&gt;&lt;img src=x onerror=alert(1)&gt;" in page
    tables = parse(page)
    assert evil_policy in [name for name, _ in tables.tables["tracking"]]
    assert evil_scenario in [name for name, _ in tables.tables["audit"]]
    assert len(tables.scripts) == 1  # the page's own, and no other


def test_the_page_is_self_contained(doc):
    pareto = (BOARD / "pareto.png").read_bytes()
    page = leaderboard_page(doc, {"pareto.png": pareto})
    tables = parse(page)
    assert tables.images and all(src.startswith("data:image/png;base64,") for src in tables.images)
    assert tables.scripts == [{}]  # inline, no src
    assert not re.search(r"""(?:src|href)=["']?(?:https?:)?//""", page)
    assert "<link" not in page and "@import" not in page
    assert "Content-Security-Policy" in page and "default-src 'none'" in page


def _without_stress(doc):
    """The document as a leaderboard without ladders would be."""
    out = copy.deepcopy(doc)
    out["ladders"] = {}
    out["scenarios"] = {n: e for n, e in out["scenarios"].items() if e["track"] != "stress"}
    for entry in out["policies"].values():
        entry["tracks"].pop("stress", None)
        entry["per_scenario"] = {
            n: v for n, v in entry["per_scenario"].items() if n in out["scenarios"]
        }
    return out


def test_stress_and_ladders_render_when_present(doc):
    assert 'id="ladders"' in leaderboard_page(doc)  # the committed leaderboard has them
    doc = _without_stress(doc)
    assert 'id="ladders"' not in leaderboard_page(doc)
    staged = copy.deepcopy(doc)
    levels = [2.0, 4.0, 6.0]
    names = [f"gust@{v:g}" for v in levels]
    staged["ladders"] = {
        "gust": {"field": "wind.gust[0].amplitude", "levels": levels,
                 "feasibility_limit": 4.0, "scenarios": names},
    }  # fmt: skip
    for name in names:
        staged["scenarios"][name] = {**staged["scenarios"]["paper"], "track": "stress"}
    for i, entry in enumerate(staged["policies"].values()):
        for name in names:
            entry["per_scenario"][name] = entry["per_scenario"]["paper"]
        entry["tracks"]["stress"] = {
            "tolerance_fraction": i / 20, "tolerance_fraction_ci95": None,
            "rmse_gmean_m": 0.002, "rmse_gmean_m_ci95": None, "rank": i + 1,
            "ladders": {"gust": {"tolerance": 4.0, "tolerance_index": 1, "levels": levels,
                                 "rmse_m": [0.001, 0.002, float(i)],
                                 "failure_rate": [0.0, 0.0, 0.5]}},
        }  # fmt: skip
    tables = parse(leaderboard_page(staged))
    assert sorted(n for n, _ in tables.tables["stress"]) == sorted(doc["policies"])
    assert "tolerance: gust" in tables.headers["stress"]
    rmse = tables.tables["ladder gust rmse_m"]
    assert sorted(n for n, _ in rmse) == sorted(doc["policies"])
    assert [float(v) for _, v in rmse[0][1][2:]] == [1.0, 2.0, 0.0]  # mm
    assert "ladder gust failure_rate" in tables.tables


def test_non_finite_and_missing_values_are_shown_not_sorted(doc):
    staged = copy.deepcopy(doc)
    entry = staged["policies"]["msmc"]["tracks"]["tracking"]
    entry["rmse_ratio_gmean"], entry["tv_ratio_gmean"] = None, math.nan
    cells = dict(parse(leaderboard_page(staged)).tables["tracking"])["msmc"]
    assert cells[2] == ("—", None)
    assert cells[3][1] is None


def test_the_committed_page_is_the_committed_json_drawn(doc):
    figures = {n: (BOARD / n).read_bytes() for n in ("pareto.png", "fragility.png")}
    assert (BOARD / "index.html").read_text(encoding="utf-8") == leaderboard_page(doc, figures)


def test_the_views_are_redrawn_from_the_json_alone(tmp_path, capsys):
    (tmp_path / "leaderboard.json").write_bytes((BOARD / "leaderboard.json").read_bytes())
    assert render.main(["--out", str(tmp_path)]) == 0
    for name in ("leaderboard.json", "leaderboard.md", "leaderboard.csv", "index.html"):
        assert (tmp_path / name).read_bytes() == (BOARD / name).read_bytes(), name
    assert (tmp_path / "pareto.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert out.startswith("wrote ") and out.count(str(tmp_path)) == len(os.listdir(tmp_path)) == 6


def test_the_page_is_written_with_the_other_views(tmp_path, doc):
    staged = copy.deepcopy(doc)
    for entry in staged["policies"].values():  # no ratios: no figure, nothing to embed
        entry["tracks"]["tracking"]["rmse_ratio_gmean"] = None
    staged["ladders"] = {}  # no ladders: no fragility curves either
    paths = write_leaderboard_views(tmp_path, staged)
    assert sorted(p.name for p in paths) == sorted(os.listdir(tmp_path))
    assert "index.html" in os.listdir(tmp_path) and "pareto.png" not in os.listdir(tmp_path)
    assert (tmp_path / "index.html").read_text(encoding="utf-8") == leaderboard_page(staged)


def test_redrawing_a_missing_or_broken_leaderboard_is_one_line(tmp_path, capsys):
    assert render.main(["--out", str(tmp_path)]) == 2
    (tmp_path / "leaderboard.json").write_text("{not json")
    assert render.main(["--out", str(tmp_path)]) == 2
    (tmp_path / "leaderboard.json").write_text("[1, 2]")
    assert render.main(["--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 3 and all(line.startswith("error: ") for line in err)
    assert "not found" in err[0] and "not JSON" in err[1] and "not a leaderboard" in err[2]
    assert sorted(os.listdir(tmp_path)) == ["leaderboard.json"]


# ------------------------------------------------------------------ in a browser
@pytest.fixture(scope="module")
def browser():
    required = bool(os.environ.get("CABLE_BENCH_REQUIRE_BROWSER"))
    missing = None
    try:
        import selenium  # noqa: F401
    except ImportError:
        missing = "selenium is not installed (pip install -e '.[docs]')"
    if missing is None and None in screenshot.browser_paths():
        missing = "chromium or chromedriver not found (apt-get install chromium chromium-driver)"
    if missing is not None:
        if required:
            pytest.fail(f"CABLE_BENCH_REQUIRE_BROWSER is set but {missing}")
        pytest.skip(missing)
    driver = screenshot.chromium()
    try:
        driver.get((BOARD / "index.html").resolve().as_uri())
        yield driver
    finally:
        driver.quit()


def _order(driver, table: str, column: int) -> list[tuple[str, str | None]]:
    script = (
        "return Array.from(document.querySelector('table[data-table=\"' + arguments[0] + "
        "'\"]').tBodies[0].rows).map(r => [r.dataset.name, "
        "r.cells[arguments[1]].dataset.value === undefined ? null : "
        "r.cells[arguments[1]].dataset.value]);"
    )
    return [tuple(x) for x in driver.execute_script(script, table, column)]


def _click_header(driver, table: str, column: int) -> None:
    from selenium.webdriver.common.by import By

    heads = driver.find_elements(By.CSS_SELECTOR, f'table[data-table="{table}"] thead th')
    heads[column].click()


def test_no_console_errors(browser):
    severe = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    assert severe == []


def test_every_policy_has_its_row_in_the_browser(browser, doc):
    for track in present_tracks(doc):
        names = [name for name, _ in _order(browser, track.name, 0)]
        assert names == doc["ranking"][track.name]


def test_a_click_on_a_header_sorts_by_that_column(browser, doc):
    tracks = {t.name: t for t in TRACKS}
    tv = tracks["tracking"].headlines[1]  # TV ratio: its order differs from the ranking's
    values = {p: e["tracks"]["tracking"][tv.key] for p, e in doc["policies"].items()}
    ascending = sorted(values, key=lambda p: values[p])
    assert ascending != doc["ranking"]["tracking"]
    _click_header(browser, "tracking", 3)
    order = _order(browser, "tracking", 3)
    assert [p for p, _ in order] == ascending
    numbers = [float(v) for _, v in order]
    assert numbers == sorted(numbers)
    _click_header(browser, "tracking", 3)
    assert [p for p, _ in _order(browser, "tracking", 3)] == ascending[::-1]
    # Negative margins sort as numbers, not as text ("-251" before "-75" before "4.5").
    _click_header(browser, "audit", 2)
    margins = [float(v) for _, v in _order(browser, "audit", 2)]
    assert margins == sorted(e["audit"]["min_margin_n"] for e in doc["scenarios"].values())
    # A text column sorts by its text.
    _click_header(browser, "tracking", 1)
    names = [p for p, _ in _order(browser, "tracking", 1)]
    assert names == sorted(names, key=lambda p: p.replace(" †", ""))


def test_every_figure_loads(browser):
    sizes = browser.execute_script(
        "return Array.from(document.images).map(i => [i.complete, i.naturalWidth]);"
    )
    assert sizes and all(done and width > 0 for done, width in sizes)


if __name__ == "__main__":
    sys.exit(pytest.main([__file__]))
