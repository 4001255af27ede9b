"""The reports as a person sees them: rendered by headless Chromium (Debian's package, installed
by `make test`), with the page's JavaScript run: no console errors, the metric table and the
interactive plots drawn."""

from __future__ import annotations

import re
import shutil
import subprocess

import pytest

from hil.rig import load_rig
from logs.compare import compare_run
from logs.reader import read_recording
from logs.report import write_report
from logs.synthetic import Response, record_synthetic_run, synthetic_profile

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def render(url: str, tmp_path, width: int = 1200) -> tuple[str, list[str]]:
    """(DOM after the page's scripts ran, console messages) of `url`."""
    assert CHROMIUM, "chromium is not installed: `make sysdeps` (apt-get install chromium) installs it"
    profile = tmp_path / f"chromium-profile-{width}"
    r = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", f"--user-data-dir={profile}",
                        f"--window-size={width},900", "--enable-logging=stderr", "--v=0",
                        "--virtual-time-budget=5000", "--dump-dom", url],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    console = re.findall(r':CONSOLE:\d+\] "(.*)", source: ', r.stderr)
    return r.stdout, console


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    d = tmp_path_factory.mktemp("report")
    path = record_synthetic_run(d / "run.mcap", synthetic_profile(3.0), Response(late_cycles=(40,)),
                                events=((1.0, "warning", "missed_cycle", "cycle 100 read timed out"),))
    rec = read_recording(path)
    return write_report(rec, compare_run(rec, load_rig().comparison), d / "out")


def test_static_report_renders_with_its_table_and_figures(report, tmp_path):
    dom, console = render(report["html"].as_uri(), tmp_path)
    assert not [m for m in console if "Uncaught" in m or "rror" in m], console
    assert "<h2>Metrics</h2>" in dom and 'class="num"' in dom and "hoist_speed.rmse_pct" in dom
    assert dom.count("data:image/png;base64,") == 3  # Figs 14, 15 and the timing histogram, embedded
    assert 'href="report_interactive.html"' in dom


def test_interactive_report_draws_its_plots_without_errors(report, tmp_path):
    assert (report["interactive"].parent / "plotly.min.js").exists()
    dom, console = render(report["interactive"].as_uri(), tmp_path)
    assert not [m for m in console if "Uncaught" in m], console
    # plotly replaces the placeholder div with its SVG layers only when it ran and drew.
    assert 'class="main-svg"' in dom and "hoist motor speed / rpm" in dom
    assert "setpoints sent / mA" in dom


def test_the_render_check_sees_a_broken_page(tmp_path):
    """The check can fail: a page whose plotting library is missing draws nothing and logs an error."""
    page = tmp_path / "broken.html"
    page.write_text('<html><body><div id="p"></div><script src="plotly.min.js"></script>'
                    '<script>Plotly.newPlot("p", [{y: [1, 2]}]);</script></body></html>')
    dom, console = render(page.as_uri(), tmp_path)
    assert 'class="main-svg"' not in dom
    assert any("Uncaught" in m and "Plotly" in m for m in console), console
