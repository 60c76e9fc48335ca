"""dpp report in a real browser: headless Chromium (Debian's package, installed by the test
when missing) driven by Playwright opens the report from disk, with no console error, no
network request, every section and figure drawn; and a report of a recording whose
metadata and names carry HTML and script runs none of it."""

import json
import time
from pathlib import Path

import pytest
from playwright import sync_api as playwright  # the dev extra (make setup installs it)

from reports.html import build_report
from reports.source import open_source
from test_report_data import BROWSER_ARGS, XSS, chromium, make_dataset, make_xss_recording


@pytest.fixture(scope="module")
def browser():
    exe = chromium()
    with playwright.sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, args=BROWSER_ARGS, headless=True)
        yield b
        b.close()


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    root = tmp_path_factory.mktemp("browser")
    d = make_dataset(root)
    full = build_report(open_source(d["ds"]), root / "full", fit=d["fit"], compare=[d["eval"]])
    xss = make_xss_recording(root)
    evil_cmp = root / (XSS[1] + ".json")
    evil_cmp.write_text(Path(d["eval"]).read_text())
    bad = build_report(open_source([xss]), root / "xss", compare=[evil_cmp], fit=None)
    return {"full": full, "xss": bad, "root": root}


class Page:
    """A page opened from disk with everything it does recorded."""

    def __init__(self, browser, index: str):
        self.console, self.errors, self.requests, self.dialogs, self.failed = [], [], [], [], []
        self.page = browser.new_page(viewport={"width": 1400, "height": 1000})
        pg = self.page
        pg.on("console", lambda m: self.console.append((m.type, m.text)))
        pg.on("pageerror", lambda e: self.errors.append(str(e)))
        pg.on("request", lambda r: self.requests.append(r.url))
        pg.on("requestfailed", lambda r: self.failed.append(r.url))

        def dialog(d):
            self.dialogs.append(d.message)
            d.dismiss()

        pg.on("dialog", dialog)
        t = time.perf_counter()
        pg.goto(Path(index).resolve().as_uri())
        pg.wait_for_selector("html[data-ready='1']", timeout=60_000)
        self.ready_s = time.perf_counter() - t

    def attr(self, name: str) -> str:
        return self.page.evaluate(f"document.documentElement.getAttribute({json.dumps(name)})")


def test_report_opens_offline_with_every_section_and_figure(browser, reports):
    r = reports["full"]
    p = Page(browser, r.index)
    try:
        pg = p.page
        assert p.errors == [] and [m for m in p.console if m[0] in ("error", "warning")] == []
        base = Path(r.out_dir).resolve().as_uri()
        assert p.requests and all(u.startswith(base + "/") for u in p.requests), p.requests
        assert sorted(u.rsplit("/", 1)[1] for u in p.requests) == ["index.html", "plotly-cartesian.min.js", "report.css",
                                                                 "report.js"]
        assert p.failed == []
        manifest = json.loads(pg.inner_text("#report-manifest"))
        assert manifest["sections"] == r.sections and manifest["figures"] == r.figures and manifest["missing"] == []
        for sid in r.sections:
            sec = pg.locator(f"section#{sid}")
            assert sec.count() == 1 and sec.locator("h2").inner_text().strip()
            assert pg.locator(f'nav#toc a[href="#{sid}"]').count() == 1
        assert p.attr("data-failed") == "0" and int(p.attr("data-rendered")) == len(r.figures)
        for fid in r.figures:
            fig = pg.locator(f"figure#{fid}")
            assert fig.locator("div.plot[data-drawn='1'] svg.main-svg").count() >= 1, fid
            cap = fig.locator("figcaption").inner_text()
            assert cap.startswith("Figure ") and len(cap) > 40, (fid, cap)
        # the prepares graphs are drawn (inline SVG with a caption)
        assert pg.locator("#fits figure.svg svg.graph").count() >= 2
        # the episode filter hides rows that do not match
        rows = pg.locator("#episode-table tbody tr")
        n = rows.count()
        pg.fill("#episode-filter", "no-such-run")
        assert pg.locator("#episode-table tbody tr:visible").count() == 0 and n > 0
        # interactive: plotly's mode bar (zoom, pan, reset) is there
        assert pg.locator(".modebar").count() >= len(r.figures)
        assert p.ready_s < 60  # a hang guard; the 3 s goal is measured by benchmarks/bench_report.py (1,000 episodes)
    finally:
        p.page.close()


def test_script_in_metadata_and_names_does_not_run(browser, reports):
    r = reports["xss"]
    p = Page(browser, r.index)
    try:
        pg = p.page
        pg.wait_for_timeout(300)
        assert p.dialogs == [] and p.errors == []
        assert [m for m in p.console if m[0] == "error"] == []
        # nothing was fetched, in particular not the image "x" of the injected <img src=x>
        assert sorted(u.rsplit("/", 1)[1] for u in p.requests) == ["index.html", "plotly-cartesian.min.js", "report.css",
                                                                 "report.js"]
        assert pg.locator("img").count() == 0
        n_scripts = pg.evaluate("document.scripts.length")
        ours = pg.evaluate("Array.from(document.scripts).filter(s => s.type === 'application/json' || "
                           "/assets\\/(plotly-cartesian\\.min|report)\\.js$/.test(s.src)).length")
        assert n_scripts == ours
        # the strings are shown, as text
        pg.evaluate("document.querySelectorAll('details').forEach(d => d.open = true)")
        text = pg.inner_text("body")
        assert XSS[0] in text and XSS[1] in text and XSS[2].replace("\\", "") in text
        assert p.attr("data-failed") == "0"
    finally:
        p.page.close()


def test_the_place_task_and_deployment_search_draw(browser, tmp_path):
    from dpp.resources import HAND_TUNED, default_text
    from ingest.deployment import read_deployment
    from ingest.stages.deploy import deploy
    from ingest.stages.simulate import simulate_batch
    from pipeline.params import config_from_toml

    fixtures = Path(__file__).resolve().parent.parent / "fixtures"
    cfg = config_from_toml((fixtures / "workspace_cup.toml").read_text())
    dep = read_deployment(fixtures / "deployment_cup.json")
    simulate_batch(tmp_path / "rec", 4, 15, cfg, default_text(HAND_TUNED), deployment=dep)
    deploy(cfg, dep.spec, tmp_path / "study", trials=3, throws=2, seed=4)
    r = build_report(open_source([str(tmp_path / "rec")]), tmp_path / "rep", search=[tmp_path / "study"])
    assert {"place", "search"} <= set(r.sections)
    p = Page(browser, r.index)
    try:
        pg = p.page
        assert p.errors == [] and [m for m in p.console if m[0] in ("error", "warning")] == []
        assert p.attr("data-failed") == "0" and int(p.attr("data-rendered")) == len(r.figures)
        for sid in ("place", "search"):
            figs = pg.locator(f"section#{sid} figure")
            assert figs.count() >= 2
            for i in range(figs.count()):
                assert figs.nth(i).locator("div.plot[data-drawn='1'] svg.main-svg").count() >= 1, (sid, i)
    finally:
        p.page.close()
