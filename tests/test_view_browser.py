"""The live view in a real browser: Debian's chromium, driven by Playwright for Python (no browser download).

As root the fixture installs chromium with apt-get when it is missing (as the vcan fixture installs QEMU);
without root and without chromium the test skips with the reason, except in CI (``CI=true``), where it fails.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _unavailable(reason: str) -> None:
    if os.environ.get("CI") == "true":
        pytest.fail(reason, pytrace=False)
    pytest.skip(reason)


def _chromium() -> str | None:
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found is None and os.geteuid() == 0 and shutil.which("apt-get"):
        env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
        install = ["apt-get", "-o", "DPkg::Lock::Timeout=300", "install", "-y", "--no-install-recommends", "chromium"]
        if subprocess.run(install, env=env, capture_output=True).returncode != 0:
            subprocess.run(["apt-get", "-o", "DPkg::Lock::Timeout=300", "update"], env=env, capture_output=True)
            subprocess.run(install, env=env, capture_output=True)
        found = shutil.which("chromium")
    return found


@pytest.fixture(scope="module")
def browser() -> Iterator:
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _unavailable("playwright is not installed (pip install -e '.[test]')")
    chromium = _chromium()
    if chromium is None:
        _unavailable("no chromium: install Debian's chromium package (apt-get install chromium) as root")
    with sync_playwright() as pw:
        # launch() gives the browser a fresh profile of its own (Playwright refuses --user-data-dir here)
        b = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def sim(tmp_path: Path) -> Iterator[tuple[subprocess.Popen, str, Path]]:
    """A running ``canhil sim --view`` (played at half real time: 20 s, so that a browser slowed by a busy host
    still finds it running), its address with the token, and its summary file."""
    summary = tmp_path / "summary.json"
    proc = subprocess.Popen([sys.executable, "-m", "canhil", "sim", "--scenario", "dlc", "--view", "0",
                             "--view-speed", "0.5", "--view-linger", "300", "--summary", str(summary), "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    url = None
    try:
        for line in proc.stderr:
            m = re.search(r"live view with controls at (\S+)", line)
            if m:
                url = m.group(1)
                break
        assert url, "canhil sim --view printed no address"
        yield proc, url, summary
    finally:
        proc.terminate()
        proc.communicate(timeout=60)


def _number(page, key: str):
    return json.loads(page.get_attribute(f"#num-{key}", "data-value"))


def test_the_panel_follows_the_run_shows_its_summary_and_its_controls_act_on_the_loop(browser, sim, tmp_path):
    proc, url, summary_file = sim
    page = browser.new_page(viewport={"width": 1400, "height": 1300})
    problems: list[str] = []
    page.on("pageerror", lambda e: problems.append(str(e)))
    page.on("requestfailed", lambda r: problems.append(f"request failed: {r.url}"))
    page.goto(url)
    page.wait_for_function("Number(document.querySelector('#plot-yaw').dataset.points) >= 100", timeout=60_000)
    assert page.inner_text("#access") == "controls"
    page.select_option("#attack-kind", "injection")
    page.click("#attack-start", timeout=5_000)  # the run is still going: the controls are there
    page.wait_for_function("document.querySelector('#actions').textContent.includes('start attack')", timeout=30_000)

    page.click("#pause", timeout=5_000)  # the run waits while a second browser joins (slow on a busy host)
    page.wait_for_selector("#state.paused", timeout=30_000)

    watcher = browser.new_page()  # a second browser, without the token: it watches only
    watcher.goto(url.split("?")[0])
    watcher.wait_for_function("document.querySelector('#access').textContent === 'watch only'", timeout=30_000)
    assert not watcher.is_visible("#controls")
    assert not watcher.is_visible("#attack-start")
    watcher.close()

    page.bring_to_front()
    page.click("#resume", timeout=5_000)
    page.wait_for_selector("#state.running", timeout=30_000)
    page.wait_for_timeout(500)
    page.click("#attack-stop", timeout=5_000)
    page.wait_for_selector("#state.done", timeout=120_000)
    page.wait_for_timeout(700)  # one more poll of the summary

    summary = json.loads(summary_file.read_text())
    # the page's numbers are the run's own summary
    assert _number(page, "rms_yaw_error_deg_s") == summary["rms_yaw_error_deg_s"]
    assert _number(page, "max_abs_fyf_n") == summary["max_abs_fyf_n"]
    assert _number(page, "loop_delay_p99") == summary["loop_delay_s"]["p99_s"]
    assert _number(page, "bus_load_peak") == summary["bus_load"]["peak"]
    assert _number(page, "commands_applied") == summary["commands_applied"]
    e2e = sum(n for side in summary["e2e_errors"].values() for kinds in side.values() for n in kinds.values())
    assert _number(page, "e2e_errors") == e2e
    assert page.inner_text("#num-rms_yaw_error_deg_s") == f"{summary['rms_yaw_error_deg_s']:.3f} deg/s"
    assert page.inner_text("#num-loop_delay_p99") == f"{1e3 * summary['loop_delay_s']['p99_s']:.3f} ms"
    # the click is in the summary, with its time, and the attack really ran
    actions = summary["actions"]
    assert [a["action"] for a in actions] == ["start attack", "pause", "resume", "stop attack"]
    start, stop = actions[0]["t_s"], actions[3]["t_s"]
    assert 0 < start <= actions[1]["t_s"] == actions[2]["t_s"] < stop < 10  # no emulated time passed in the pause
    assert summary["attacks"] == [{"attack": f"injection:{start:g}-{stop:g}",
                                   "frames_sent": summary["attacks"][0]["frames_sent"]}]
    assert summary["attacks"][0]["frames_sent"] > 0
    assert summary["commands_used_by_sender"].get("ATK", 0) > 0
    assert int(page.get_attribute("#plot-yaw", "data-points")) >= 999  # the whole run, 10 ms rows
    assert problems == []
    page.screenshot(path=str(tmp_path / "live-view.png"), full_page=True)
