"""The README as the front door, the site's generated parts, and the site's strict build."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

import cable_env
from cable_env.bench.reporting import track_table
from cable_env.task.observation import OBSERVATION

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text(encoding="utf-8")
MAX_README_LINES = 150


@pytest.fixture(scope="module")
def hooks():
    spec = importlib.util.spec_from_file_location("docs_hooks", ROOT / "docs" / "hooks.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _board() -> dict:
    return json.loads((ROOT / "leaderboard" / "leaderboard.json").read_text(encoding="utf-8"))


def _code_blocks(text: str) -> list[tuple[str, str]]:
    return re.findall(r"^```(\w*)\n(.*?)^```$", text, flags=re.MULTILINE | re.DOTALL)


def test_readme_is_short_and_opens_with_the_two_commands():
    assert len(README.splitlines()) <= MAX_README_LINES
    (lang1, first), (lang2, second) = _code_blocks(README)[:2]
    assert lang1 == lang2 == "bash"
    assert first.count("\n") == second.count("\n") == 1  # one command line each
    assert first.startswith("python3.11 -m venv .venv") and "pip install ." in first
    assert first.rstrip().endswith("python evaluate.py --policy msmc")
    # The second is what CI runs: the same install and checks as .ci/run.
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    steps = [s.strip() for s in second.split("&&")]
    install = " && ".join(s for s in steps if s.startswith("pip install"))
    assert install in ci
    for step in steps[steps.index("ruff check .") :]:
        assert re.search(rf"^{re.escape(step)}$", ci, flags=re.MULTILINE), step


def test_readme_headline_table_is_the_committed_leaderboards():
    assert track_table(_board(), "tracking") in README
    assert track_table(_board(), "stress") in README


def test_readme_stress_numbers_are_the_committed_leaderboards():
    """The stress paragraph's tolerances and RMSEs, read back from leaderboard.json."""
    doc = _board()
    stress = {p: e["tracks"]["stress"]["ladders"] for p, e in doc["policies"].items()}
    limit = {n: lad["feasibility_index"] for n, lad in doc["ladders"].items()}
    observer = ["msmc", "pd-dob", "pid-dob", "smc-dob", "residual"]
    for ladder in ("gust", "turbulence"):  # one level past the limit, alike
        assert {stress[p][ladder]["tolerance_index"] for p in [*observer, "mpc"]} == {
            limit[ladder] + 1
        }
    for ladder, mpc, others in (("winch-lag", 0.3, 0.2), ("sensor-noise", 0.01, 0.0075),
                                ("delay", 1, 2)):  # fmt: skip
        assert (
            stress["mpc"][ladder]["tolerance"] == mpc == stress["residual-mpc"][ladder]["tolerance"]
        )
        assert {stress[p][ladder]["tolerance"] for p in observer} == {others}
    assert "`mpc` and\n`residual-mpc` go further on `winch-lag` (0.3 s against 0.2 s)" in README


def test_readme_links_point_at_files():
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", README)
    assert links
    for link in links:
        if "://" not in link:
            assert (ROOT / link).exists(), link


def test_every_readme_docs_link_is_a_page_of_the_nav():
    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    pages = set(re.findall(r":\s*([\w-]+\.md)$", nav, flags=re.MULTILINE))
    on_disk = {p.name for p in (ROOT / "docs").glob("*.md")}
    assert pages == on_disk  # every page is in the nav, every nav entry exists
    linked = set(re.findall(r"\(docs/([\w-]+\.md)\)", README))
    assert linked == pages - {"index.md"}  # the site's home is the README's own content


def test_fills_come_from_the_leaderboard(hooks):
    board = _board()
    page = SimpleNamespace(file=SimpleNamespace(src_uri="x.md"))
    text = (
        "{{ board: policies.mpc.tracks.tracking.rmse_ratio_gmean | .3f }} / "
        "{{ board: policies | len }} / {{ board: meta.seeds | seeds }} / "
        "{{ board: policies.msmc.per_scenario.paper.rmse_m.mean | mm.1f }} / \\{{ literal }}"
    )
    mpc = board["policies"]["mpc"]["tracks"]["tracking"]["rmse_ratio_gmean"]
    paper = 1000 * board["policies"]["msmc"]["per_scenario"]["paper"]["rmse_m"]["mean"]
    assert hooks.on_page_markdown(text, page=page) == (
        f"{mpc:.3f} / {len(board['policies'])} / 0–4 / {paper:.1f} / {{{{ literal }}}}"
    )


@pytest.mark.parametrize(
    "text",
    [
        "{{ board: policies.nobody.tracks }}",
        "{{ board: meta.seeds.99 }}",
        "{{ board: meta.git_sha | .2f }}",
        "<!-- generated: no-such-block -->",
        "<!-- generated: track-table no-such-track -->",
    ],
)
def test_a_fill_the_leaderboard_cannot_answer_stops_the_build(hooks, text):
    from mkdocs.exceptions import PluginError

    page = SimpleNamespace(file=SimpleNamespace(src_uri="results.md"))
    with pytest.raises(PluginError, match=r"results\.md"):
        hooks.on_page_markdown(text, page=page)


def test_the_catalogue_lists_every_registered_scenario(hooks):
    table = hooks.scenario_catalogue()
    rows = [line for line in table.splitlines()[2:]]
    assert [r.split("|")[1].strip(" `") for r in rows] == [
        *cable_env.scenario_names("test"),
        *cable_env.scenario_names("train"),
    ]
    for name in cable_env.scenario_names():
        assert " ".join(cable_env.get_scenario(name).description.split()) in table


@pytest.mark.slow
def test_the_site_builds_strictly(tmp_path):
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1", "PYTHONPATH": str(ROOT)}
    res = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    # The generated parts are there: the env manual with its observation table (completed
    # at import), every scenario, the committed leaderboard page beside the docs.
    environment = (tmp_path / "environment" / "index.html").read_text(encoding="utf-8")
    for field in OBSERVATION:
        assert f"<code>{field.name}</code>" in environment
    assert "{observation_table}" not in environment and ":class:" not in environment
    scenarios = (tmp_path / "scenarios" / "index.html").read_text(encoding="utf-8")
    for name in cable_env.scenario_names():
        assert f"<code>{name}</code>" in scenarios
    results = (tmp_path / "results" / "index.html").read_text(encoding="utf-8")
    assert "{{" not in results and "generated:" not in results
    page = (tmp_path / "leaderboard" / "index.html").read_bytes()
    assert page == (ROOT / "leaderboard" / "index.html").read_bytes()
