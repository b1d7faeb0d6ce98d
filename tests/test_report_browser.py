"""The page of `cdmtool analyze report` in a real headless browser (Chromium through
Playwright) with the network blocked: its title, its tables' cells, every image decoded, no
console error. Skipped only when /usr/bin/chromium is absent (`make test` installs it)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from test_analyze_logs import invoke, write_known_log

CHROMIUM = Path("/usr/bin/chromium")

pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason="no /usr/bin/chromium")


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> tuple[Path, dict]:
    folder = tmp_path_factory.mktemp("browser")
    logs = (write_known_log(folder / "1-unloaded.mcap"),
            write_known_log(folder / "2-loaded.mcap", load_g=100.0, sag_mm=3.0))
    result = invoke("analyze", "report", *logs, "-o", folder / "report", "-j", 1)
    assert result.exit_code == 0, result.output
    out = folder / "report"
    return out / "report.html", json.loads((out / "report.json").read_text())


def test_the_report_renders_offline_with_its_tables_and_images(report):
    from playwright.sync_api import sync_playwright

    page_path, summary = report
    problems: list[str] = []
    blocked: list[str] = []

    def route(r):
        if r.request.url.startswith("file://"):
            r.continue_()
        else:
            blocked.append(r.request.url)
            r.abort()

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM))
        try:
            page = browser.new_page()
            page.route("**/*", route)
            page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: problems.append(str(e)))
            page.on("requestfailed", lambda r: problems.append(f"failed: {r.url}"))
            page.goto(page_path.resolve().as_uri(), wait_until="load")
            assert page.title() == "cdmtool report"
            images = page.eval_on_selector_all(
                "img", "els => els.map(e => [e.complete, e.naturalWidth, e.naturalHeight])")
            tables = page.eval_on_selector_all(
                "table:not(.meta)", "ts => ts.map(t => Array.from(t.rows).map("
                "r => Array.from(r.cells).map(c => c.textContent)))")
            meta = page.eval_on_selector_all("table.meta th", "els => els.map(e => e.textContent)")
        finally:
            browser.close()
    assert problems == [] and blocked == []
    assert len(images) == 3  # Fig. 11, and Fig. 9 of each log
    assert all(complete and width > 0 and height > 0 for complete, width, height in images)
    stiffness, cables, modules = tables[0], tables[1], tables[2]
    assert stiffness[0][:4] == ["loaded", "ΔD [mm]", "F [N]", "K [N/m]"]
    entry = summary["stiffness"][0]["loaded"][0]
    assert stiffness[1][1] == f"{entry['delta_d_mm']:.3f}" == "3.000"
    assert stiffness[1][3] == f"{entry['stiffness_n_m']:.2f}"
    assert [row[0] for row in cables[1:]] == [f"{c:02d}" for c in range(1, 13)]
    first = summary["logs"][0]["velocity"]["cables"][0]["acceleration"]
    assert cables[1][1] == f"{first['min_mm_s']:+.4f}" and cables[1][3] == f"{first['rms_mm_s']:.4f}"
    assert [row[0] for row in modules[1:]] == ["1", "2", "3", "4"]
    assert {"load_g", "move_start_s", "config"} <= set(meta)
