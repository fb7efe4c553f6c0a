"""The leaderboard as one static HTML page (``leaderboard/index.html``).

What the page holds, from the same :class:`~callibench.leaderboard.Table` objects as the
Markdown and LaTeX tables (so the cells are the same text):

* semantic tables: ``<caption>``, ``<thead>`` with ``scope="col"`` (and ``scope="colgroup"``
  for Table II's column groups), one ``<tbody>`` for the methods and one for the references
  (kept apart when sorting), the method name as ``<th scope="row">``;
* a sticky header row and a sticky method column inside a scroll box per table, so a
  25-column table scrolls sideways on its own without the page doing so;
* click-to-sort columns: each header is a button; the sort key of a cell is its leading
  number (``data-v``), missing values last; a few lines of inline script, no external asset;
* each baseline method linked to its README (``../baselines/<family>/README.md``: the link
  is relative to the page in ``leaderboard/`` of the repository);
* the scale cards (``scale.csv`` beside the page, written by ``callibench leaderboard
  --scale``) in a column beside the tables, each table linking the cards of its splits.

Output is deterministic: the same summary and scale file give the same bytes.
"""

from __future__ import annotations

import csv
import html
import re
from pathlib import Path
from typing import Any, Sequence

__all__ = ["render_page", "read_scale_cards", "ScaleCardView"]

_NUMBER = re.compile(r"^-?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")

_STYLE = """
:root{--line:#d0d0d0;--head:#f4f4f4;--ref:#555}
*{box-sizing:border-box}
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0 1rem 2rem;color:#111;line-height:1.35}
h1{font-size:1.5rem;margin:1rem 0 .3rem}h2{font-size:1.1rem;margin:1.6rem 0 .4rem}
.layout{display:grid;grid-template-columns:minmax(0,1fr) minmax(16rem,30rem);gap:1.5rem;align-items:start}
@media (max-width:1100px){.layout{grid-template-columns:minmax(0,1fr)}}
.scroll{overflow:auto;max-height:85vh;border:1px solid var(--line);max-width:100%}
table{border-collapse:separate;border-spacing:0;font-variant-numeric:tabular-nums}
td,th{padding:3px 8px;border-bottom:1px solid var(--line);text-align:right;white-space:nowrap}
thead{position:sticky;top:0;z-index:2}
thead th{background:var(--head);vertical-align:bottom}
th[scope=row],thead th.m{text-align:left;position:sticky;left:0;background:#fff;z-index:1}
thead th.m{background:var(--head);z-index:3}
th[scope=colgroup]{text-align:center;border-left:2px solid var(--line)}
th button{font:inherit;font-weight:600;background:none;border:0;padding:0;cursor:pointer;color:inherit;text-align:inherit}
th[aria-sort=ascending] button::after{content:" \\25B2"}th[aria-sort=descending] button::after{content:" \\25BC"}
tbody.refs tr:first-child>*{border-top:2px solid #000}
tbody.refs td,tbody.refs th{color:var(--ref);font-style:italic}
caption{caption-side:bottom;text-align:left;font-size:.85rem;padding:.4rem 0;max-width:60rem;white-space:normal}
.partial{color:#a00;font-weight:600}
aside{position:sticky;top:0;max-height:100vh;overflow:auto}
aside table{font-size:.8rem}aside h3{font-size:.95rem;margin:1rem 0 .2rem}aside p{font-size:.8rem;margin:.2rem 0}
nav ul{margin:.2rem 0;padding-left:1.2rem;font-size:.85rem;columns:2 28rem}
table.card th:first-child{text-align:left}
""".strip()

# Sorting: a click on a header button sorts every <tbody> of its table by that column (the
# references stay below the methods), ascending first, then descending; empty keys last.
_SCRIPT = """
(function(){
function key(c){var v=c?c.getAttribute("data-v"):null;return v===null||v===""?null:(isNaN(+v)?v:+v);}
function cmp(a,b){if(a===null)return b===null?0:1;if(b===null)return -1;
return typeof a==="number"&&typeof b==="number"?a-b:String(a).localeCompare(String(b));}
document.querySelectorAll("table.lb thead button").forEach(function(btn){
btn.addEventListener("click",function(){
var th=btn.parentNode,table=th.closest("table"),col=+th.getAttribute("data-col");
var asc=th.getAttribute("aria-sort")!=="ascending";
table.querySelectorAll("thead th[aria-sort]").forEach(function(h){h.removeAttribute("aria-sort");});
th.setAttribute("aria-sort",asc?"ascending":"descending");
table.querySelectorAll("tbody").forEach(function(tb){
var rows=Array.prototype.slice.call(tb.rows);
rows.sort(function(r,s){var a=key(r.cells[col]),b=key(s.cells[col]);
if(a===null||b===null)return cmp(a,b);return asc?cmp(a,b):cmp(b,a);});
rows.forEach(function(r){tb.appendChild(r);});});});});
})();
""".strip()


class ScaleCardView:
    """One split's scale card as read back from ``scale.csv``: ``values[condition][metric]`` =
    (mean, low, high); conditions and metrics in file order."""

    def __init__(self, split: str, n_split: int) -> None:
        self.split = split
        self.n_split = n_split
        self.values: dict[str, dict[str, tuple[float, float, float]]] = {}
        self.metrics: list[str] = []

    @property
    def anchor(self) -> str:
        return "scale-" + re.sub(r"[^A-Za-z0-9_-]+", "-", self.split)


def read_scale_cards(path: str | Path) -> dict[str, ScaleCardView]:
    """The cards of ``scale.csv`` (columns split, n_split, condition, metric, mean, low, high, ...),
    keyed by ``"<dataset>/<split>"``. Raises ValueError naming the file and line for a row that
    does not parse; a missing file gives {}."""
    path = Path(path)
    if not path.is_file():
        return {}
    cards: dict[str, ScaleCardView] = {}
    with path.open(newline="", encoding="utf-8") as f:
        for ln, r in enumerate(csv.DictReader(f), start=2):
            try:
                card = cards.setdefault(r["split"], ScaleCardView(r["split"], int(r["n_split"])))
                mean, low, high = float(r["mean"]), float(r["low"]), float(r["high"])
                metric, cond = r["metric"], r["condition"]
            except (KeyError, TypeError, ValueError) as e:
                raise ValueError(f"{path}:{ln}: not a scale-card row ({type(e).__name__}: {e}); "
                                 "rebuild it with `callibench leaderboard --scale`") from None
            if metric not in card.metrics:
                card.metrics.append(metric)
            card.values.setdefault(cond, {})[metric] = (mean, low, high)
    return cards


def _sort_key(text: str) -> str:
    """The leading number of a cell ("0.97 [0.95, 0.99]" -> "0.97", "3 of 5 (0)" -> "3"), or ""."""
    m = _NUMBER.match(text.strip())
    return m.group(0) if m else ""


def _readme_links() -> dict[str, str]:
    """Method name -> the relative link of its family's README, for every registered baseline."""
    from ..methods import BASELINES

    return {name: f"../baselines/{spec.partition(':')[0]}/README.md" for name, spec in BASELINES.items()}


def _splits_of(t: Any) -> list[str]:
    """``"<dataset>/<split>"`` of every line cell of a table, sorted."""
    return sorted({f"{g.dataset}/{g.split}" for _, _, cells in t.lines for g in cells if g is not None})


def _header_rows(t: Any) -> list[str]:
    """One header row, or two where the table has titled column groups (Table II)."""
    titled = any(gt for gt, _ in t.groups)
    cols: list[str] = []
    for _, columns in t.groups:
        cols.append("n (failed)")
        cols += [c.header() for c in columns]
    col_cells = [f'<th scope="col" data-col="{i + 1}"><button type="button">{html.escape(h)}</button></th>'
                 for i, h in enumerate(cols)]
    method = '<th scope="col" class="m" data-col="0"{rs}><button type="button">Method</button></th>'
    if not titled:
        return ["<tr>" + method.format(rs="") + "".join(col_cells) + "</tr>"]
    groups = "".join(f'<th scope="colgroup" colspan="{len(columns) + 1}">{html.escape(gt)}</th>'
                     for gt, columns in t.groups)
    return ["<tr>" + method.format(rs=' rowspan="2"') + groups + "</tr>", "<tr>" + "".join(col_cells) + "</tr>"]


def _table_html(t: Any, idx: int, cards: dict[str, ScaleCardView], links: dict[str, str]) -> list[str]:
    from ..leaderboard import _caption, _cells, partial_lines

    hid = f"t{idx}"
    out = [f'<section aria-labelledby="{hid}">', f'<h2 id="{hid}">{html.escape(t.title)}</h2>']
    partial = partial_lines(t)
    if partial:  # also in the caption (every format); here where the eye lands first
        out.append(f'<p class="partial">partial (fewer samples than the split): {html.escape("; ".join(partial))}</p>')
    here = [cards[s] for s in _splits_of(t) if s in cards]
    if here:
        out.append("<p>Scale card" + ("s" if len(here) > 1 else "") + ": "
                   + ", ".join(f'<a href="#{c.anchor}">{html.escape(c.split)}</a>' for c in here) + "</p>")
    out.append(f'<div class="scroll" tabindex="0" role="region" aria-labelledby="{hid}">')
    out.append(f'<table class="lb"><caption>{html.escape(_caption(t))}</caption>')
    out.append("<thead>" + "".join(_header_rows(t)) + "</thead>")
    bodies: dict[bool, list[str]] = {False: [], True: []}
    for (label, ref, row), (_, _, cells) in zip(_cells(t), t.lines):
        method = next((g.method for g in cells if g is not None), "")
        name = html.escape(label)
        if method in links:
            name = f'<a href="{links[method]}">{name}</a>'
        tds = "".join(f'<td data-v="{_sort_key(x)}">' + (f"<strong>{html.escape(x)}</strong>" if b else html.escape(x))
                      + "</td>" for x, b in row)
        bodies[ref].append(f'<tr><th scope="row" data-v="{html.escape(label)}">{name}</th>{tds}</tr>')
    for ref, rows in bodies.items():
        if rows:
            out.append(f'<tbody class="{"refs" if ref else "methods"}">' + "\n".join(rows) + "</tbody>")
    out += ["</table>", "</div>", "</section>"]
    return out


def _card_html(c: ScaleCardView) -> list[str]:
    heads = "".join(f'<th scope="col">{html.escape(m)}</th>' for m in c.metrics)
    rows = []
    for cond, vals in c.values.items():
        cells = "".join(
            f'<td title="[{vals[m][1]:.3f}, {vals[m][2]:.3f}]">{vals[m][0]:.3f}</td>' if m in vals else "<td>–</td>"
            for m in c.metrics)
        rows.append(f'<tr><th scope="row">{html.escape(cond)}</th>{cells}</tr>')
    return [f'<h3 id="{c.anchor}">{html.escape(c.split)} (n = {c.n_split})</h3>',
            '<div class="scroll" tabindex="0" role="region" aria-label="scale card ' + html.escape(c.split) + '">',
            f'<table class="card"><caption>Mean over the split; hover a value for its 95% interval</caption>'
            f'<thead><tr><th scope="col">condition</th>{heads}</tr></thead><tbody>' + "\n".join(rows)
            + "</tbody></table></div>"]


def render_page(summary: Sequence[Any], *, scale_csv: str | Path | None = None) -> str:
    """The leaderboard page of ``summary`` (:func:`callibench.leaderboard.summarize`), with the
    scale cards of ``scale_csv`` (None or a missing file: no cards) beside the tables."""
    from ..leaderboard import build_tables

    tables = build_tables(summary)
    cards = read_scale_cards(scale_csv) if scale_csv is not None else {}
    links = _readme_links()
    out = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
           '<meta name="viewport" content="width=device-width, initial-scale=1">',
           "<title>callibench leaderboard</title>", f"<style>{_STYLE}</style>", "</head>", "<body>",
           "<header><h1>callibench leaderboard</h1>",
           "<p>Built from stored result rows by <code>callibench leaderboard</code>. Click a column header to sort "
           "by it (again to reverse); references stay below the methods.</p>"]
    if tables:
        out.append("<nav aria-label=\"tables\"><ul>" + "".join(
            f'<li><a href="#t{i}">{html.escape(t.title)}</a></li>' for i, t in enumerate(tables)) + "</ul></nav>")
    out += ["</header>", '<div class="layout">', "<main>"]
    for i, t in enumerate(tables):
        out += _table_html(t, i, cards, links)
    if not tables:
        out.append("<p>No result rows.</p>")
    out.append("</main>")
    if cards:
        out += ['<aside aria-label="scale cards"><h2>Scale cards</h2>',
                "<p>What the image metrics' values mean on each split: known predictions (blank, the reference, "
                "damaged references) scored against the split's own references (leaderboard/scale.md).</p>"]
        for c in cards.values():
            out += _card_html(c)
        out.append("</aside>")
    out += ["</div>", f"<script>{_SCRIPT}</script>", "</body>", "</html>"]
    return "\n".join(out) + "\n"
