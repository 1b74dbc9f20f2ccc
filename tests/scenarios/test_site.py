"""``flightbench site``: a static site checked in a real headless browser (Debian's chromium).

The browser is driven through playwright with ``executable_path`` set to the system's
chromium (playwright's own browser download is never used); without chromium the browser
tests are skipped with that reason, the static checks still run.
"""

from __future__ import annotations

import shutil
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest
from rich.console import Console

from scenarios.cli import main
from scenarios.config.schema import validate
from scenarios.report.leaderboard.model import CSV_FIELDS
from scenarios.report.site import MARKER, build_site
from scenarios.run.runner import run_scenarios

REPO = Path(__file__).resolve().parents[2]
TINY = {
    "name": "tiny-site",
    "backends": ["lti-thesis"],
    "task": {"duration_s": 4.0},
    "agents": [{"name": "q", "kind": "tabular", "params": {"k_qpf": 0.05},
                "safety": ["pure", "qpf-backtracking"]}],
    "protocol": {"episodes": 6, "greedy_every": 3, "greedy_last": 1, "decay_at": [3],
                 "train_seeds": [0], "eval_seeds": [100], "checkpoint_every": 0,
                 "trainer": "gymnasium"},
    "log": {"telemetry": "eval"},
}
REPORT = """# A report

Made by `flightbench something`. See [the other report](sub/other.md#part),
[the data](data.csv), [outside](https://example.org/page) and [gone](missing.md).

| a | b |
|---|---|
| 1 | 2 |

![a figure](plot.png)
"""


def tiny_png(path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    figure = Figure(figsize=(1, 1))
    figure.add_subplot().plot([0, 1], [1, 0])
    figure.savefig(path)  # matplotlib writes its web address into a text chunk


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    base = tmp_path_factory.mktemp("site")
    status, _ = run_scenarios([validate(TINY)], base / "runs", 1,
                              Console(file=open("/dev/null", "w")))  # noqa: SIM115
    assert status == 0
    results = base / "results"
    (results / "sub").mkdir(parents=True)
    (results / "figures").mkdir()
    (results / "README.md").write_text(REPORT)
    (results / "sub" / "other.md").write_text("# Other\n\n## part\n\nback to [top](../README.md)\n")
    (results / "data.csv").write_text("a,b\n1,2\n")
    tiny_png(results / "plot.png")
    tiny_png(results / "figures" / "learning-x.png")
    out = base / "site"
    assert main(["site", "--out", str(out), "--results", str(base / "runs"),
                 "--reports", str(results)]) == 0
    return out


class Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.targets = []

    def handle_starttag(self, tag, attrs):
        for name, value in attrs:
            if (tag, name) in (("a", "href"), ("img", "src"), ("link", "href"),
                               ("script", "src")):
                self.targets.append(value)


def local_targets(page: Path) -> list[str]:
    parser = Links()
    parser.feed(page.read_text())
    return parser.targets


def assert_self_contained(out: Path) -> None:
    """No http(s) URL in any file; every a/img of every page leads to a file of the site."""
    for path in out.rglob("*"):
        if path.is_file():
            data = path.read_bytes().lower()
            assert b"http://" not in data and b"https://" not in data, path
    for page in out.rglob("*.html"):
        for target in local_targets(page):
            assert not urlparse(target).scheme, f"{page}: {target}"
            file = target.split("#")[0]
            if file:
                assert (page.parent / unquote(file)).resolve().is_file(), f"{page}: {target}"


def test_the_site_holds_the_pages_and_nothing_from_outside(site):
    assert (site / MARKER).is_file()
    assert (site / "index.html").is_file() and (site / "leaderboard.csv").is_file()
    assert len(list((site / "runs").glob("*.html"))) == 2
    assert (site / "reports" / "README.html").is_file()
    assert (site / "reports" / "sub" / "other.html").is_file()
    assert (site / "figures" / "learning-x.png").is_file()
    assert_self_contained(site)
    report = (site / "reports" / "README.html").read_text()
    assert "<table>" in report and 'src="plot.png"' in report
    assert 'href="sub/other.html#part"' in report and 'href="data.csv"' in report
    assert "outside" in report and "missing.md" not in report  # kept as text, unlinked
    run_page = next((site / "runs").glob("*qpf-backtracking*.html")).read_text()
    assert "<svg" in run_page and "git_commit" in run_page and "qpf-backtracking" in run_page


def test_the_committed_results_make_a_self_contained_site(tmp_path):
    counts = build_site(tmp_path / "site", tmp_path / "no-store", REPO / "results")
    assert counts["tables"] > 0 and counts["reports"] > 0 and counts["runs"] == 0
    reports = tmp_path / "site" / "reports"
    for report in ("fidelity/transfer.html", "fidelity/vt900-h20000/report.html",
                   "gridworld/README.html", "sensitivity/README.html",
                   "calibration/README.html"):  # every study's report is on the site
        assert (reports / report).is_file(), report
    assert_self_contained(tmp_path / "site")


def test_a_folder_that_is_not_a_site_is_never_replaced(tmp_path, capsys):
    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "data.txt").write_text("keep me")
    assert main(["site", "--out", str(precious), "--results", str(tmp_path / "none"),
                 "--reports", str(REPO / "results")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0] and "not a site" in err[0]
    assert sorted(p.name for p in precious.iterdir()) == ["data.txt"]
    assert main(["site", "--out", str(tmp_path / "s"), "--reports", str(tmp_path / "nope")]) == 2
    assert "--reports" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_a_site_is_rebuilt_in_place(site, tmp_path):
    out = tmp_path / "again"
    build_site(out, tmp_path / "none", REPO / "results")
    (out / "stale.html").write_text("old")
    build_site(out, tmp_path / "none", REPO / "results")
    assert not (out / "stale.html").exists() and (out / "index.html").is_file()
    assert [p.name for p in tmp_path.iterdir()] == ["again"]  # no temporary left


# --------------------------------------------------------------- in the browser
@pytest.fixture(scope="module")
def browser():
    executable = shutil.which("chromium")
    if executable is None:
        pytest.skip("chromium is not installed (apt-get install -y chromium)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright (the test extra)")
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=executable, headless=True,
                                             args=["--no-sandbox"])
        yield browser
        browser.close()


@pytest.fixture
def page(browser):
    page = browser.new_page()
    errors = []
    page.on("console", lambda msg: errors.append(msg.text) if msg.type == "error" else None)
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.on("requestfailed", lambda request: errors.append(f"failed: {request.url}"))
    page.errors = errors
    yield page
    page.close()


def column(page, table, header):
    headers = table.locator("thead th").all_inner_texts()
    index = [h.strip(" ▲▼") for h in headers].index(header)
    return [row.locator("td").nth(index).inner_text() for row in table.locator("tbody tr").all()]


def test_index_opens_from_file_without_errors_and_its_links_resolve(site, page):
    page.goto((site / "index.html").as_uri())
    assert page.title().startswith("flightbench leaderboard")
    hrefs = page.eval_on_selector_all("a[href]", "els => els.map(e => e.href)")
    srcs = page.eval_on_selector_all("img[src]", "els => els.map(e => e.src)")
    assert hrefs
    for url in hrefs + srcs:
        parsed = urlparse(url)
        assert parsed.scheme == "file", url
        assert Path(unquote(parsed.path)).is_file(), url
    page.goto((site / "figures.html").as_uri())
    assert page.eval_on_selector_all("img", "els => els.every(e => e.naturalWidth > 0)")
    page.goto((site / "reports" / "README.html").as_uri())
    assert page.eval_on_selector_all("img", "els => els.every(e => e.naturalWidth > 0)")
    assert page.errors == []


def test_clicking_a_header_sorts_the_rows(site, page):
    page.goto((site / "index.html").as_uri())
    table = page.locator("section.filterable table").first
    before = column(table=table, page=page, header="safety")
    assert sorted(before) == ["pure", "qpf-backtracking"]
    table.locator("thead th", has_text="safety").click()
    ascending = column(page, table, "safety")
    table.locator("thead th", has_text="safety").click()
    descending = column(page, table, "safety")
    assert ascending == sorted(before) and descending == sorted(before, reverse=True)
    assert ascending != descending
    assert page.errors == []


def test_the_filter_box_hides_rows(site, page):
    page.goto((site / "index.html").as_uri())
    rows = page.locator("section.filterable:not([data-key=runs]) tbody tr")
    runs = page.locator("section[data-key=runs] tbody tr")
    assert rows.count() == 2 and runs.count() == 2
    page.fill("#filter", "backtracking")
    visible = [r for r in rows.all() if r.is_visible()]
    assert len(visible) == 1 and "qpf-backtracking" in visible[0].inner_text()
    assert [r.is_visible() for r in runs.all()].count(True) == 1
    page.fill("#filter", "no-such-agent")
    assert page.locator("section.filterable").first.is_hidden()
    page.fill("#filter", "")
    assert all(r.is_visible() for r in rows.all())
    assert page.errors == []


def test_a_site_inside_the_results_folder_is_not_copied_into_the_next(tmp_path):
    results = tmp_path / "results"
    (results / "sub").mkdir(parents=True)
    (results / "sub" / "README.md").write_text("# Sub\n")
    tiny_png(results / "sub" / "plot.png")
    build_site(results / "site", tmp_path / "none", results)
    build_site(results / "site", tmp_path / "none", results)
    assert not (results / "site" / "reports" / "site").exists()
    assert (results / "site" / "reports" / "sub" / "plot.png").is_file()


@pytest.mark.parametrize("text, expected", [
    ("backend,agent\njsbsim,q\n", "line 1: header backend, agent"),
    (",".join(CSV_FIELDS) + "\n"
     "jsbsim,fast,20000,100,benchmark,q,pure,False,100,1,m,1,0,2,5,\n",
     "line 2: vt_fps='fast': expected a number"),
])
def test_a_malformed_leaderboard_csv_exits_2_naming_it(tmp_path, capsys, text, expected):
    results = tmp_path / "results"
    results.mkdir()
    (results / "leaderboard.csv").write_text(text)
    out = tmp_path / "site"
    assert main(["site", "--out", str(out), "--results", str(tmp_path / "none"),
                 "--reports", str(results)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "leaderboard.csv" in err[0] and expected in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]  # nothing written


def test_local_reports_and_stores_beside_the_results_are_not_published(tmp_path):
    """``results/reports`` (written without --publish) and the stores are no site report."""
    results = tmp_path / "results"
    for folder in ("fidelity", "reports/fidelity", "sweeps/s", "runs/r"):
        (results / folder).mkdir(parents=True)
        (results / folder / "README.md").write_text(f"# {folder}\n")
    build_site(tmp_path / "site", tmp_path / "none", results)
    reports = sorted(p.relative_to(tmp_path / "site" / "reports").as_posix()
                     for p in (tmp_path / "site" / "reports").rglob("*.html"))
    assert reports == ["fidelity/README.html"]
