"""``flightbench site --out DIR``: the results as a static web site that works from ``file://``.

The folder is self-contained: plain HTML pages with their style and a small script inline,
no server, no external URL (no CDN, no web font; an ``http(s)://`` in a report's text is
written without its scheme). It holds

* ``index.html``: the leaderboard, one sortable table per backend x trim condition x
  protocol (training episodes), with one filter box over all of them; the list of runs,
  the reports and the figures;
* ``leaderboard.csv``: the rows behind those tables;
* ``runs/<run>.html``: one page per run of the store: status, the resolved config, the
  provenance, the aggregates and the learning curve (inline SVG);
* ``reports/``: every Markdown report of the results folder (``fidelity/``,
  ``gridworld/``, ``sensitivity/``, ``calibration/`` and the others) rendered to HTML with
  the ``markdown`` package, beside the images and CSV files they sit with;
* ``figures/``: the PNGs of the results folder's ``figures/``, on ``figures.html``.

PNG files are copied without their text chunks (matplotlib writes its home page into one).

Where the leaderboard comes from
    The store's complete runs, aggregated by :mod:`scenarios.report.leaderboard`; when the
    store holds none (a fresh clone: ``results/runs`` is not committed), the results
    folder's committed ``leaderboard.csv``. :func:`leaderboard_csv` is the one place that
    reads it, through the leaderboard's own strict reader.

The folder is built beside ``DIR`` and moved onto it when complete; an existing ``DIR`` is
only replaced when it is a site this command made (it holds :data:`MARKER`).
"""

from __future__ import annotations

import argparse
import html
import json
import math
import os
import re
import secrets
import shutil
import struct
import tempfile
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import markdown
from rich.console import Console

from scenarios.errors import UserError
from scenarios.report.leaderboard.aggregate import load_runs
from scenarios.report.leaderboard.csvfile import CsvRow, read_csv
from scenarios.report.leaderboard.model import (
    CSV_FIELDS,
    RANKING_RULE,
    TableKey,
    table_title,
    training_episodes,
)
from scenarios.report.leaderboard.render import build_leaderboard
from scenarios.results import store
from scenarios.results.jsonio import read_jsonl
from scenarios.results.stats import Cell
from scenarios.results.store import REPORTS

__all__ = ["MARKER", "build_site", "leaderboard_csv", "register"]

#: The file that marks a folder as a site this command wrote (and may replace).
MARKER = ".flightbench-site"
DEFAULT_RESULTS = Path("results")
_COPIED = (".png", ".csv")
#: Folders of the results folder that hold no published report (:func:`_report_sources`).
_NOT_REPORTS = ("runs", "sweeps", "figures", REPORTS)
_URL = re.compile(r"\b(https?):/{2}", re.IGNORECASE)


# ------------------------------------------------------------- leaderboard
def leaderboard_csv(store_root: Path, results_dir: Path,
                    tmp: Path) -> tuple[dict[TableKey, list[CsvRow]], str, str]:
    """The leaderboard's tables as ``leaderboard.csv`` holds them, its text, and its source.

    The one adapter between the site and :mod:`scenarios.report.leaderboard`: the store's
    complete runs aggregated by its ``build_leaderboard`` (into ``tmp``), or the committed
    csv when the store holds no complete run, both read by the leaderboard's own strict
    :func:`~scenarios.report.leaderboard.csvfile.read_csv` (a malformed file is a
    :class:`~scenarios.errors.UserError` naming the file, the line and the field). Returns
    no tables and the bare header when there is neither.
    """
    complete = load_runs(store_root)[0] if store_root.is_dir() else []
    if complete:
        build_leaderboard(store_root, tmp)
        path, source = tmp / "leaderboard.csv", f"the results store {store_root}"
    else:
        path = results_dir / "leaderboard.csv"
        source = f"the committed {path} (the store {store_root} holds no complete run)"
        if not path.is_file():
            return ({}, ",".join(CSV_FIELDS) + "\n",
                    f"nothing: {store_root} holds no complete run and {path} does not exist")
    tables = read_csv(path)
    return tables, path.read_text(encoding="utf-8"), source


@dataclass
class _Table:
    """One leaderboard table: its rows (ranked) and the metrics any of them has, in order."""

    key: TableKey
    rows: list[CsvRow]

    @property
    def metrics(self) -> list[str]:
        """The metric columns, in the csv's order."""
        return list(dict.fromkeys(metric for row in self.rows for metric in row.cells))

    @property
    def title(self) -> str:
        return table_title(self.key)  # the leaderboard's own title, "(canonical)" included


def _cell(cell: Cell) -> str:
    if cell.mean is None:
        return '<td data-value="">—</td>'
    ci = (f' <span class="ci">[{cell.low:.3g}, {cell.high:.3g}]</span>'
          if cell.low is not None and cell.high is not None else "")
    return f'<td data-value="{cell.mean!r}">{cell.mean:.4g}{ci}</td>'


# ------------------------------------------------------------------- pages
_STYLE = """
body{font-family:system-ui,sans-serif;margin:1.5rem auto;max-width:80rem;padding:0 1rem;
color:#222}
nav a{margin-right:1rem}table{border-collapse:collapse;margin:.5rem 0 1.5rem;font-size:.85rem}
th,td{border:1px solid #ccc;padding:.25rem .5rem;text-align:left;vertical-align:top}
td[data-value]{text-align:right}th{background:#f2f2f2}
table.sortable th{cursor:pointer;user-select:none}
th[data-order=asc]::after{content:" \\25B2"}
th[data-order=desc]::after{content:" \\25BC"}.ci{color:#777;font-size:.75rem}
pre{background:#f6f6f6;padding:.75rem;overflow:auto;font-size:.8rem}
#filter{font-size:1rem;padding:.3rem;width:24rem;margin:.5rem 0}
img{max-width:100%}figure{display:inline-block;margin:.5rem;max-width:38rem}
.note{color:#555}
"""

_SCRIPT = """
function sortBy(th){
  const table=th.closest("table"), body=table.tBodies[0], col=th.cellIndex;
  const asc=th.dataset.order!=="asc";
  table.querySelectorAll("th").forEach(h=>delete h.dataset.order);
  th.dataset.order=asc?"asc":"desc";
  const key=r=>{const c=r.cells[col];const v=("value" in c.dataset)?c.dataset.value
    :c.textContent.trim();const n=parseFloat(v);return v===""?null:(isNaN(n)?v:n);};
  const rows=Array.from(body.rows).sort((a,b)=>{
    const x=key(a),y=key(b);
    if(x===null||y===null)return (x===null)-(y===null);
    const c=(typeof x==="number"&&typeof y==="number")?x-y:String(x).localeCompare(String(y));
    return asc?c:-c;});
  rows.forEach(r=>body.appendChild(r));
}
document.querySelectorAll("table.sortable th").forEach(th=>
  th.addEventListener("click",()=>sortBy(th)));
const box=document.getElementById("filter");
if(box){box.addEventListener("input",()=>{
  const words=box.value.toLowerCase().split(/\\s+/).filter(w=>w);
  document.querySelectorAll("section.filterable").forEach(s=>{
    const head=s.dataset.key.toLowerCase();let shown=0;
    s.querySelectorAll("tbody tr").forEach(r=>{
      const text=head+" "+r.textContent.toLowerCase();
      r.hidden=!words.every(w=>text.includes(w));shown+=r.hidden?0:1;});
    s.hidden=shown===0;});
});}
"""


def _page(title: str, body: str, depth: int = 0) -> str:
    """A whole HTML page; links of the navigation bar relative to a page ``depth`` deep."""
    up = "../" * depth
    nav = (f'<nav><a href="{up}index.html">leaderboard</a><a href="{up}figures.html">'
           f'figures</a><a href="{up}leaderboard.csv">leaderboard.csv</a></nav>')
    return _offline(
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f'<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{html.escape(title)} — flightbench</title><style>{_STYLE}</style></head>"
        f"<body>{nav}<h1>{html.escape(title)}</h1>\n{body}\n<script>{_SCRIPT}</script>"
        f"</body></html>\n")


def _offline(text: str) -> str:
    """The text with every ``http(s)://`` scheme dropped: the site links nowhere outside."""
    return _URL.sub("", text)


def _table_html(headers: Sequence[str], rows: Iterable[str], css: str = "sortable") -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    return (f'<table class="{css}"><thead><tr>{head}</tr></thead><tbody>'
            + "".join(rows) + "</tbody></table>")


def _leaderboard_html(tables: Sequence[_Table], run_links: Mapping[tuple, list[str]]) -> str:
    parts = []
    for table in tables:
        headers = ["rank", "agent", "safety", "seeds", *table.metrics, "runs"]
        rows = []
        for row in table.rows:
            links = run_links.get((*table.key[:3], row.agent, row.safety, row.episodes), [])
            runs = " ".join(links) or "—"
            cells = "".join(_cell(row.cells[m]) if m in row.cells
                            else '<td data-value="">—</td>' for m in table.metrics)
            # a metric's seeds are those where it applies: the row's, the most of any metric
            seeds = max(cell.n for cell in row.cells.values())
            rows.append(f'<tr><td data-value="{row.rank}">{row.rank}</td>'
                        f"<td>{html.escape(row.agent)}</td><td>{html.escape(row.safety)}</td>"
                        f'<td data-value="{seeds}">{seeds}</td>{cells}'
                        f"<td>{runs}</td></tr>")
        parts.append(f'<section class="filterable" data-key="{html.escape(table.title)}">'
                     f"<h2>{html.escape(table.title)}</h2>{_table_html(headers, rows)}"
                     "</section>")
    return "\n".join(parts)


def _run_file(run_id: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]", "_", run_id) + ".html"


def _grid_key(record: Mapping[str, Any]) -> tuple[str, float, float, str, str, int]:
    """A run's leaderboard table and row, as :class:`CsvRow` and its table key hold them."""
    grid = record["grid"]
    return (grid["backend"], float(grid["vt_fps"]), float(grid["h_ft"]), grid["agent"],
            grid["safety"], training_episodes(record))


def _learning_curve_svg(rows: Sequence[Mapping[str, Any]]) -> str:
    """Training return per episode as an inline SVG (greedy episodes as dots)."""
    points = [(int(r["episode"]), float(r["return"]), bool(r.get("greedy")))
              for r in rows if r.get("return") is not None and math.isfinite(r["return"])]
    if len(points) < 2:
        return '<p class="note">No learning curve: fewer than two training episodes.</p>'
    width, height, pad = 640.0, 240.0, 40.0
    xs, ys = [p[0] for p in points], [p[1] for p in points]
    x0, x1 = min(xs), max(xs) or 1
    y0, y1 = min(ys), max(ys)
    y1 = y1 if y1 > y0 else y0 + 1.0

    def at(x: float, y: float) -> str:
        return (f"{pad + (x - x0) / max(x1 - x0, 1) * (width - 2 * pad):.1f},"
                f"{height - pad - (y - y0) / (y1 - y0) * (height - 2 * pad):.1f}")

    line = " ".join(at(x, y) for x, y, _ in points)
    dots = "".join(f'<circle cx="{at(x, y).split(",")[0]}" cy="{at(x, y).split(",")[1]}" '
                   'r="3" fill="#d62728"/>' for x, y, greedy in points if greedy)
    labels = (f'<text x="{pad}" y="{height - 8}" font-size="11">episode {x0}</text>'
              f'<text x="{width - pad}" y="{height - 8}" font-size="11" '
              f'text-anchor="end">episode {x1}</text>'
              f'<text x="4" y="{pad - 8}" font-size="11">return {y1:.4g}</text>'
              f'<text x="4" y="{height - pad + 14}" font-size="11">{y0:.4g}</text>')
    return (f'<svg role="img" aria-label="learning curve" width="{width:g}" '
            f'height="{height:g}" viewBox="0 0 {width:g} {height:g}">'
            f'<rect x="{pad}" y="{pad}" width="{width - 2 * pad}" height="{height - 2 * pad}" '
            f'fill="none" stroke="#999"/><polyline points="{line}" fill="none" '
            f'stroke="#1f77b4" stroke-width="1.5"/>{dots}{labels}</svg>'
            '<p class="note">Training return per episode (as the agent was rewarded); red '
            "dots: greedy episodes.</p>")


def _mapping_table(values: Mapping[str, Any]) -> str:
    rows = [f"<tr><td>{html.escape(str(k))}</td><td>{html.escape(_plain(v))}</td></tr>"
            for k, v in values.items()]
    return _table_html(["key", "value"], rows)


def _plain(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, dict | list):
        return json.dumps(value, sort_keys=True)
    return str(value)


def _run_page(run: store.RunState) -> str:
    parts = [f"<p>Status: <b>{html.escape(run.status)}</b>"
             + (f" — {html.escape(run.reason)}" if run.reason else "") + "</p>"]
    summary = run.summary or {}
    episodes = run.path / store.EPISODES
    if episodes.is_file():
        try:
            parts += ["<h2>Learning curve</h2>", _learning_curve_svg(read_jsonl(episodes))]
        except (OSError, ValueError) as exc:
            parts.append(f'<p class="note">{html.escape(store.EPISODES)} unreadable: '
                         f"{html.escape(str(exc))}</p>")
    if summary:
        train = {k: v for k, v in (summary.get("train") or {}).items() if k != "final_greedy"}
        parts += ["<h2>Training</h2>", _mapping_table(train)]
        for mode, aggregates in (summary.get("eval") or {}).items():
            parts += [f"<h2>Evaluation, shield {html.escape(mode)}</h2>",
                      _mapping_table(aggregates)]
        parts += ["<h2>Provenance</h2>", _mapping_table(summary.get("provenance") or {})]
    if run.config is not None:
        parts += ["<h2>Config</h2>",
                  f"<pre>{html.escape(json.dumps(run.config, indent=2, sort_keys=True))}</pre>"]
    return _page(f"run {run.run_id}", "\n".join(parts), depth=1)


# ----------------------------------------------------------------- reports
_LINK = re.compile(r'<a href="([^"]*)"([^>]*)>(.*?)</a>', re.DOTALL)
_IMAGE = re.compile(r'<img alt="([^"]*)" src="([^"]*)"[^>]*>')


def _local_target(source: Path, target: str, results_dir: Path) -> str | None:
    """A report's link ``target`` as it is named in the site, or ``None`` if not there.

    There: a report, or a file :func:`_report_sources` carries into ``reports/``.
    """
    if target.startswith("#"):
        return target
    if ":" in target.split("/")[0] or target.startswith("/"):
        return None  # another scheme, or an absolute path: not in the site
    path, _, anchor = target.partition("#")
    resolved = (source.parent / path).resolve()
    if resolved not in {p.resolve() for p in _report_sources(results_dir)}:
        return None
    if resolved.suffix == ".md":
        path = str(Path(path).with_suffix(".html"))
    return path + (f"#{anchor}" if anchor else "")


def _render_report(source: Path, results_dir: Path) -> str:
    """One Markdown report as HTML, its links kept only where they lead inside the site."""
    body = markdown.markdown(source.read_text(), extensions=["tables", "fenced_code"],
                             output_format="html")

    def link(match: re.Match[str]) -> str:
        target = _local_target(source, html.unescape(match[1]), results_dir)
        if target is None:
            return f"<span>{match[3]}</span>"
        return f'<a href="{html.escape(target)}"{match[2]}>{match[3]}</a>'

    def image(match: re.Match[str]) -> str:
        target = _local_target(source, html.unescape(match[2]), results_dir)
        if target is None:
            return f"<em>[{match[1]}]</em>"
        return f'<img alt="{match[1]}" src="{html.escape(target)}">'

    body = _IMAGE.sub(image, _LINK.sub(link, body))
    return body


def _report_sources(results_dir: Path) -> list[Path]:
    """The results folder's reports and the files beside them that ``reports/`` carries.

    Left out: the stores (``runs/``, ``sweeps/``), ``figures/`` (the site's own
    ``figures/``), ``reports/`` (what commands wrote beside the store without ``--publish``:
    local, not the published results), the leaderboard csv (the site's own), hidden files,
    and an earlier site written inside the folder (it would be copied into itself).
    """
    sites = {marker.parent for marker in results_dir.rglob(MARKER)}
    found = []
    for path in sorted(results_dir.rglob("*")):
        relative = path.relative_to(results_dir)
        if relative.parts[0] in _NOT_REPORTS or relative == Path("leaderboard.csv") or (
                any(p.startswith(".") for p in relative.parts)) or sites & set(path.parents):
            continue
        if path.is_file() and path.suffix in (".md", *_COPIED):
            found.append(path)
    return found


def _copy(source: Path, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    if source.suffix == ".png":
        target.write_bytes(_png_without_text(source.read_bytes()))
    else:
        shutil.copyfile(source, target)


def _png_without_text(data: bytes) -> bytes:
    """A PNG with its ``tEXt``/``zTXt``/``iTXt`` chunks dropped (the image is unchanged)."""
    signature = b"\x89PNG\r\n\x1a\n"
    if not data.startswith(signature):
        return data
    out, at = [signature], len(signature)
    while at + 8 <= len(data):
        (length,) = struct.unpack(">I", data[at:at + 4])
        kind = data[at + 4:at + 8]
        end = at + 12 + length
        if kind not in (b"tEXt", b"zTXt", b"iTXt"):
            out.append(data[at:end])
        at = end
    return b"".join(out)


# -------------------------------------------------------------------- site
def build_site(out: str | os.PathLike[str], store_root: str | os.PathLike[str] = store.DEFAULT_ROOT,
               results_dir: str | os.PathLike[str] = DEFAULT_RESULTS) -> dict[str, int]:
    """Write the site into ``out`` (see the module docstring); what it holds, by kind.

    Raises:
        UserError: ``results_dir`` is not a folder, or ``out`` exists and is not a site.
    """
    target, root, results = Path(out), Path(store_root), Path(results_dir)
    if not results.is_dir():
        raise UserError(f"--reports {str(results)!r}: no such folder (expected the results "
                        "folder, e.g. results)")
    if target.exists() and (not target.is_dir() or (any(target.iterdir())
                                                    and not (target / MARKER).exists())):
        raise UserError(f"--out {str(target)!r}: exists and is not a site flightbench made; "
                        "expected a new or empty folder, or an earlier site")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.parent / f".{target.name}.{secrets.token_hex(6)}.tmp"
    tmp.mkdir()
    try:
        counts = _write_site(tmp, root, results)
        (tmp / MARKER).write_text("made by flightbench site\n")
        old = target.parent / f".{target.name}.{secrets.token_hex(6)}.old"
        if target.exists():
            target.rename(old)
        tmp.rename(target)
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return counts


def _write_site(site: Path, root: Path, results: Path) -> dict[str, int]:
    with tempfile.TemporaryDirectory() as tmp:
        read, text, source = leaderboard_csv(root, results, Path(tmp))
    tables = [_Table(key, rows) for key, rows in read.items()]
    (site / "leaderboard.csv").write_text(text, encoding="utf-8")

    runs = store.scan_runs(root)
    (site / "runs").mkdir()
    run_links: dict[tuple, list[str]] = defaultdict(list)
    run_rows = []
    for run in runs:
        page = _run_file(run.run_id)
        (site / "runs" / page).write_text(_run_page(run))
        grid = (run.config or {}).get("grid") or {}
        seed = grid.get("seed", "?")
        if run.summary is not None:
            run_links[_grid_key(run.summary)].append(
                f'<a href="runs/{html.escape(page)}">seed {html.escape(str(seed))}</a>')
        run_rows.append(
            f'<tr><td><a href="runs/{html.escape(page)}">{html.escape(run.run_id)}</a></td>'
            f"<td>{html.escape(run.status)}</td>"
            + "".join(f"<td>{html.escape(str(grid.get(k, '')))}</td>"
                      for k in ("backend", "agent", "safety", "seed")) + "</tr>")

    reports = []
    for path in _report_sources(results):
        relative = path.relative_to(results)
        if path.suffix == ".md":
            report = relative.with_suffix(".html")
            (site / "reports" / report).parent.mkdir(parents=True, exist_ok=True)
            (site / "reports" / report).write_text(_page(
                f"{results.name}/{relative}", _render_report(path, results),
                depth=len(report.parts)))
            reports.append(report)
        else:
            _copy(path, site / "reports" / relative)

    figures = sorted((results / "figures").glob("*.png")) if (results / "figures").is_dir() \
        else []
    for figure in figures:
        _copy(figure, site / "figures" / figure.name)
    gallery = "".join(
        f'<figure><img src="figures/{html.escape(f.name)}" alt="{html.escape(f.stem)}">'
        f"<figcaption>{html.escape(f.name)}</figcaption></figure>" for f in figures)
    (site / "figures.html").write_text(_page(
        "figures", gallery or '<p class="note">No figures in the results folder.</p>'))

    report_list = "".join(f'<li><a href="reports/{html.escape(p.as_posix())}">'
                          f"{html.escape(str(p.with_suffix('.md')))}</a></li>" for p in reports)
    body = (f'<p class="note">Leaderboard from {html.escape(source)}. '
            f"{html.escape(RANKING_RULE)} Click a column header to sort; "
            "type in the box to keep the rows (and tables) whose text holds every word.</p>"
            '<input id="filter" type="search" placeholder="filter: e.g. jsbsim qpf" '
            'aria-label="filter the tables">'
            + (_leaderboard_html(tables, run_links) or '<p class="note">No leaderboard.</p>')
            + (f'<section class="filterable" data-key="runs"><h2>Runs ({len(runs)})</h2>'
               + _table_html(["run", "status", "backend", "agent", "safety", "seed"], run_rows)
               + "</section>" if run_rows else
               f'<h2>Runs</h2><p class="note">The store {html.escape(str(root))} holds no '
               "runs.</p>")
            + f"<h2>Reports</h2><ul>{report_list}</ul>")
    (site / "index.html").write_text(_page("flightbench leaderboard", body))
    return {"tables": len(tables), "runs": len(runs), "reports": len(reports),
            "figures": len(figures)}


# --------------------------------------------------------------------- CLI
def cmd_site(args: argparse.Namespace, console: Console) -> int:
    """Build the site and say what it holds."""
    counts = build_site(args.out, args.results, args.reports)
    console.print(f"written: {Path(args.out) / 'index.html'} ("
                  + ", ".join(f"{n} {kind}" for kind, n in counts.items()) + ")")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``flightbench site``."""
    parser = subparsers.add_parser(
        "site", help="write the results as a static web site (works from file://)")
    parser.add_argument("--out", required=True, help="folder to write the site into")
    parser.add_argument("--results", default=str(store.DEFAULT_ROOT),
                        help="results store to read the runs from")
    parser.add_argument("--reports", default=str(DEFAULT_RESULTS),
                        help="results folder with the reports, figures and leaderboard.csv")
    parser.set_defaults(handler=cmd_site)
