"""report.html opened in a real browser (headless Chromium, Debian's ``chromium``), and its MP4.

The browser loads the page from disk with no network, takes a screenshot, and prints the DOM
after the page's load script ran: every ``<img>`` decoded (``data-images="k/k"``), the video's
metadata loaded when there is one, the sections present, and no console message (the page logs
none; a script error or failed load would show as a ``CONSOLE`` line). Where no Chromium is
installed the browser tests skip, saying so.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from fte.cli import main

CHROMIUM = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="headless Chromium not found (install Debian's 'chromium': apt-get install -y chromium)")
_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--mute-audio",
          "--no-first-run", "--virtual-time-budget=8000"]


def open_in_chromium(page: Path, shot: Path) -> tuple[str, list[str]]:
    """(DOM after load, console lines) of ``page``, and a screenshot into ``shot``."""
    url = page.resolve().as_uri()
    r = subprocess.run([CHROMIUM, *_FLAGS, "--window-size=1200,1800", "--enable-logging=stderr", "--v=0",
                        f"--screenshot={shot}", url], capture_output=True, text=True, timeout=120)
    console = [ln for ln in r.stderr.splitlines() if ":CONSOLE" in ln]
    dom = subprocess.run([CHROMIUM, *_FLAGS, "--dump-dom", url], capture_output=True, text=True, timeout=120).stdout
    return dom, console


def _body_attrs(dom: str) -> dict:
    body = re.search(r"<body([^>]*)>", dom)
    assert body, dom[:500]
    return dict(re.findall(r'data-([a-z]+)="([^"]*)"', body.group(1)))


@needs_chromium
def test_the_console_check_sees_a_script_error(tmp_path):
    # The check below must be able to fail: a page with an uncaught error logs a CONSOLE line.
    bad = tmp_path / "bad.html"
    bad.write_text("<html><body><script>throw new Error('deliberate')</script></body></html>")
    _, console = open_in_chromium(bad, tmp_path / "bad.png")
    assert any("deliberate" in ln for ln in console)


@pytest.fixture(scope="module")
def synth_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "write-a"
    assert main(["synth", "--example", "write-a", "--out", str(out), "--num-demos", "10", "--quiet"]) == 0
    return out


def test_synth_writes_report_html(synth_report):
    page = (synth_report / "report.html").read_text()
    m = json.loads((synth_report / "metrics.json").read_text())
    for sid in ("summary", "metrics", "overlays", "histograms", "worst"):
        assert f'id="{sid}"' in page
    # The worst demo by DTW is named, with its DTW, as metrics.json has it.
    worst = max(m["per_demo"], key=lambda r: r["dtw_pos_m"])
    assert f"<td>{worst['key']}</td><td>{worst['dtw_pos_m'] * 1e3:.4g}</td>" in page
    assert "src=\"http" not in page and "href=\"http" not in page  # nothing from the network


def test_no_report_skips_it(tmp_path):
    out = tmp_path / "o"
    assert main(["synth", "--example", "write-a", "--out", str(out), "--num-demos", "2", "--quiet", "--no-plots",
                 "--no-report"]) == 0
    assert (out / "metrics.json").is_file() and not (out / "report.html").exists()


@needs_chromium
def test_synth_report_in_a_browser(synth_report, tmp_path):
    shot = tmp_path / "shot.png"
    dom, console = open_in_chromium(synth_report / "report.html", shot)
    assert not console, console
    attrs = _body_attrs(dom)
    ok, total = map(int, attrs["images"].split("/"))
    assert total >= 6 and ok == total, attrs
    for sid in ("summary", "metrics", "overlays", "histograms", "worst"):
        assert f'id="{sid}"' in dom
    assert shot.is_file() and shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 20000


def test_preview_mp4_decodes_to_the_frames():
    # Encoded with PyAV (H.264), decoded with PyAV: frame count, size and content survive.
    import io

    import av

    from fte.report import preview_mp4

    yy, xx = np.mgrid[0:48, 0:64]
    frames = [np.stack([(xx * 3 + 5 * i) % 256, yy * 4, np.full_like(xx, 40 + 10 * i)], -1).astype(np.uint8)
              for i in range(12)]
    data = preview_mp4(frames, 10)
    with av.open(io.BytesIO(data)) as c:
        st = c.streams.video[0]
        assert st.codec_context.name == "h264"
        got = [f.to_ndarray(format="rgb24") for f in c.decode(st)]
    assert len(got) == 12 and got[0].shape == (48, 64, 3)
    assert np.mean(np.abs(got[5].astype(int) - frames[5].astype(int))) < 12


@pytest.mark.slow
@needs_chromium
def test_rendered_run_report_has_contact_sheets_and_a_playing_preview(tmp_path):
    out = tmp_path / "ppp"
    assert main(["synth", "--example", "push-pick-place", "--out", str(out), "--num-demos", "2", "--quiet"]) == 0
    dom, console = open_in_chromium(out / "report.html", tmp_path / "shot.png")
    assert not console, console
    attrs = _body_attrs(dom)
    assert attrs["video"] == "ok", attrs
    ok, total = map(int, attrs["images"].split("/"))
    assert ok == total
    for sid in ("cameras", "preview"):
        assert f'id="{sid}"' in dom


def test_bench_writes_report_html(tmp_path):
    out = tmp_path / "b"
    assert main(["bench", "--example", "write-a", "--out", str(out), "--num-demos", "4", "--methods", "fte",
                 "planner", "--quiet"]) == 0
    page = (out / "report.html").read_text()
    assert 'id="methods"' in page and "planner" in page and "lower is faster" in page
