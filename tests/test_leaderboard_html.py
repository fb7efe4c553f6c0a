"""The HTML leaderboard page: its structure (parsed with the standard library's HTML parser) and
its behaviour in a real headless Chromium (console clean, every table there, a click sorts)."""

from __future__ import annotations

import json
import struct
from html.parser import HTMLParser
from pathlib import Path

import pytest

from callibench.leaderboard import build_tables, load_result_rows, result_files, summarize, to_html
from callibench.viz.browser import chromium_paths
from callibench.viz.leaderboard_html import read_scale_cards

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "leaderboard" / "results"
SCALE = REPO / "leaderboard" / "scale.csv"


@pytest.fixture(scope="module")
def summary():
    return summarize(load_result_rows(result_files([RESULTS])), n_boot=100, seed=0)


class _Tags(HTMLParser):
    """Every start tag with its attributes, in order."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))


def _tags(text: str) -> list[tuple[str, dict[str, str | None]]]:
    p = _Tags()
    p.feed(text)
    return p.tags


def test_page_is_semantic_self_contained_and_deterministic(summary):
    page = to_html(summary, scale_csv=SCALE)
    assert page == to_html(summary, scale_csv=SCALE)
    tags = _tags(page)
    assert ("html", {"lang": "en"}) in tags
    assert any(t == "meta" and a.get("name") == "viewport" for t, a in tags)
    n_tables = len(build_tables(summary))
    lb = [a for t, a in tags if t == "table" and a.get("class") == "lb"]
    assert len(lb) == n_tables > 5
    assert sum(1 for t, _ in tags if t == "thead") == n_tables + len(read_scale_cards(SCALE))
    assert sum(1 for t, _ in tags if t == "caption") >= n_tables
    cols = [a for t, a in tags if t == "th" and a.get("scope") == "col"]
    assert cols and all("data-col" in a for a in cols if a.get("class") == "m" or "data-col" in a)
    assert any(t == "th" and a.get("scope") == "colgroup" for t, a in tags)  # Table II's split groups
    assert any(t == "th" and a.get("scope") == "row" for t, a in tags)
    # no external asset: no src at all, every link in the page or relative to the repository
    assert not any("src" in a for _, a in tags)
    hrefs = [a["href"] for t, a in tags if t == "a"]
    assert all(h.startswith("#") or h.startswith("../") for h in hrefs)
    for h in {h for h in hrefs if h.startswith("../")}:  # every README link resolves from leaderboard/
        assert (REPO / "leaderboard" / h).resolve().is_file(), h
    assert "../baselines/skeleton/README.md" in hrefs
    ids = {a["id"] for _, a in tags if "id" in a}
    assert {h[1:] for h in hrefs if h.startswith("#")} <= ids  # every in-page link has its target


def test_scale_cards_beside_the_tables(summary):
    cards = read_scale_cards(SCALE)
    assert "fonts/regular" in cards and cards["fonts/regular"].values["reference"]["iou"][0] == 1.0
    page = to_html(summary, scale_csv=SCALE)
    assert '<aside aria-label="scale cards">' in page
    for c in cards.values():
        assert f'id="{c.anchor}"' in page and f'href="#{c.anchor}"' in page
    assert "<aside" not in to_html(summary)  # no scale file: no cards


def test_bad_scale_file_names_file_and_line(tmp_path):
    bad = tmp_path / "scale.csv"
    bad.write_text("split,n_split,condition,metric,mean,low,high,n,move_fraction\nfonts/regular,x,blank,iou,0,0,0,1,1\n")
    with pytest.raises(ValueError, match=r"scale\.csv:2: not a scale-card row"):
        read_scale_cards(bad)


def test_partial_line_is_marked(tmp_path):
    src = RESULTS / "oracle__callibench-demo__collected__s.jsonl"
    rows = [json.loads(x) for x in src.read_text().splitlines()[:2]]
    f = tmp_path / src.name
    f.write_text("".join(json.dumps(r) + "\n" for r in rows))
    with pytest.warns(UserWarning, match="2 of 5"):
        summ = summarize(load_result_rows([f]), n_boot=20)
    page = to_html(summ)
    mark = "partial (fewer samples than the split): oracle/s on callibench-demo/collected: 2 of 5"
    assert f'class="partial">{mark}' in page
    assert page.count(mark) == 2 * len(build_tables(summ))  # the note and the caption of every table


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


@pytest.mark.slow
@pytest.mark.skipif(None in chromium_paths(), reason="needs Debian's chromium and chromium-driver "
                    "(apt-get install chromium chromium-driver; .ci/run installs them)")
def test_page_in_headless_chromium(summary, tmp_path):
    pytest.importorskip("selenium", reason="needs selenium (the dev extra)")
    from selenium.webdriver.common.by import By

    from callibench.viz.browser import headless_chromium

    page = tmp_path / "leaderboard" / "index.html"
    page.parent.mkdir()
    page.write_text(to_html(summary, scale_csv=SCALE), encoding="utf-8")
    tables = build_tables(summary)
    with headless_chromium(1400, 900) as d:
        d.get(page.as_uri())
        assert d.title == "callibench leaderboard"
        got = d.find_elements(By.CSS_SELECTOR, "table.lb")
        assert len(got) == len(tables)
        titles = [h.text for h in d.find_elements(By.CSS_SELECTOR, "main h2")]
        assert titles == [t.title for t in tables]
        # the wide Table II scrolls inside its own box, not the page
        wide = next(s for s, t in zip(d.find_elements(By.CSS_SELECTOR, "main .scroll"), tables) if t.name == "II")
        assert d.execute_script("return arguments[0].scrollWidth > arguments[0].clientWidth", wide)
        assert d.execute_script("return document.documentElement.scrollWidth <= window.innerWidth + 1")
        assert d.execute_script("return getComputedStyle(arguments[0].querySelector('thead')).position",
                                wide) == "sticky"

        # a click on a numeric header sorts that column of the methods' body; a second click reverses it
        ti = next(i for i, t in enumerate(tables) if t.name == "all" and sum(not r for _, r, _ in t.lines) >= 3)
        table = got[ti]
        header = table.find_elements(By.CSS_SELECTOR, "thead th[data-col]")[2]  # the first metric column
        col = int(header.get_attribute("data-col"))

        def column() -> list[float | None]:
            cells = d.execute_script(
                "return Array.from(arguments[0].querySelectorAll('tbody.methods tr'))"
                ".map(r => r.cells[arguments[1]].getAttribute('data-v'))", table, col)
            return [float(v) if v else None for v in cells]

        before = column()
        d.execute_script("arguments[0].scrollIntoView()", header)
        header.find_element(By.TAG_NAME, "button").click()
        up = column()
        assert header.get_attribute("aria-sort") == "ascending"
        vals = [v for v in up if v is not None]
        assert vals == sorted(vals) and sorted(vals) == sorted(v for v in before if v is not None)
        assert up[len(vals):] == [None] * (len(up) - len(vals))  # missing values last
        header.find_element(By.TAG_NAME, "button").click()
        down = [v for v in column() if v is not None]
        assert header.get_attribute("aria-sort") == "descending" and down == sorted(vals, reverse=True)
        # the references stay in their own body, below the methods
        assert d.execute_script("return arguments[0].tBodies[arguments[0].tBodies.length - 1].className",
                                table) == "refs"

        errors = [e for e in d.get_log("browser") if e.get("level") == "SEVERE"]
        assert errors == []
        shot = tmp_path / "leaderboard.png"
        d.execute_script("window.scrollTo(0, 0)")
        assert d.save_screenshot(str(shot))
    assert _png_size(shot) == (1400, 900) or _png_size(shot)[0] >= 1000
