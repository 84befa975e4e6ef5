"""The playground in a real browser: Debian's chromium, headless, driven by chromium-driver
through selenium. The truth is the command line: the page's linf_error must be the text that
`kpde run` prints for the same file and settings.

Run (after `cargo build --release`):
    KPDE_BIN=target/release/kpde python -m pytest -q tests/browser
Screenshots of a 1-D and a 2-D run go to docs/ (KPDE_SCREENSHOTS names another folder).
"""

import base64
import os
import pathlib
import subprocess
import tempfile
import urllib.parse

import pytest
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import WebDriverWait

ROOT = pathlib.Path(__file__).resolve().parents[2]
BIN = os.environ.get("KPDE_BIN", str(ROOT / "target" / "release" / "kpde"))
SHOTS = pathlib.Path(os.environ.get("KPDE_SCREENSHOTS", ROOT / "docs"))
TERMINAL = ("done", "failed", "cancelled")


@pytest.fixture(scope="module")
def server():
    p = subprocess.Popen(
        [BIN, "serve", "problems", "--port", "0"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    line = p.stdout.readline().strip()
    assert line.startswith("kpde serve: http://127.0.0.1:"), line
    yield line.removeprefix("kpde serve: ")
    p.terminate()
    assert p.wait(timeout=20) == 0


@pytest.fixture(scope="module")
def browser():
    o = webdriver.ChromeOptions()
    o.binary_location = os.environ.get("CHROMIUM", "/usr/bin/chromium")
    # As root in a container, with no network beyond this machine: no sandbox, and none of
    # chromium's own connections.
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--window-size=1500,1250",
    ):
        o.add_argument(flag)
    o.add_argument(f"--user-data-dir={tempfile.mkdtemp(prefix='kpde-chromium-')}")
    d = webdriver.Chrome(options=o, service=Service(os.environ.get("CHROMEDRIVER", "/usr/bin/chromedriver")))
    yield d
    d.quit()


def text(d, css):
    return d.find_element(By.CSS_SELECTOR, css).text


def wait_status(d, seconds=120):
    WebDriverWait(d, seconds, poll_frequency=0.1).until(lambda d: text(d, "#status") in TERMINAL)
    return text(d, "#status")


def cli_linf(file, *args):
    """linf_error as `kpde run FILE ARGS` prints it."""
    with tempfile.TemporaryDirectory() as out:
        r = subprocess.run([BIN, "run", file, "--out", out, *args], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    words = r.stdout.split()
    return words[words.index("linf_error") + 1]


def b64url(s, padded=False):
    e = base64.urlsafe_b64encode(s.encode()).decode()
    return e if padded else e.rstrip("=")


def test_a_gallery_file_runs_on_load_and_shows_the_command_lines_error(server, browser):
    browser.get(server + "?file=burgers.kpde&run=1")
    assert wait_status(browser) == "done"
    assert text(browser, "#linf-error") == cli_linf("problems/burgers.kpde")
    frames = browser.execute_script("return view.frames.length")
    assert frames == 100
    # The time slider goes back over the frames kept.
    assert browser.find_element(By.ID, "time-slider").get_attribute("max") == "99"
    SHOTS.mkdir(parents=True, exist_ok=True)
    browser.save_screenshot(str(SHOTS / "playground-1d.png"))


def test_a_share_link_carries_the_text_and_the_settings(server, browser):
    problem = (ROOT / "problems" / "transport_periodic_1d.kpde").read_text()
    query = urllib.parse.urlencode({"h": "2^-8", "eps": "2^-5", "run": "1"})
    browser.get(f"{server}?{query}#problem={b64url(problem)}")
    assert wait_status(browser) == "done"
    assert text(browser, "#linf-error") == cli_linf(
        "problems/transport_periodic_1d.kpde", "--h", "2^-8", "--eps", "2^-5"
    )
    # Padded base64url, the file's own settings.
    browser.get(f"{server}?run=1#problem={b64url(problem, padded=True)}")
    assert wait_status(browser) == "done"
    assert text(browser, "#linf-error") == cli_linf("problems/transport_periodic_1d.kpde")
    # The page's own share link round-trips.
    browser.find_element(By.ID, "share").click()
    link = browser.find_element(By.ID, "share-link").get_attribute("value")
    assert "#problem=" in link
    assert base64.urlsafe_b64decode(link.split("#problem=")[1] + "==").decode() == problem


def test_a_broken_f_is_named_at_its_line(server, browser):
    browser.get(server + "?file=burgers.kpde")
    WebDriverWait(browser, 30).until(lambda d: "Burgers" in text(d, "#title"))
    editor = browser.find_element(By.ID, "editor")
    original = editor.get_attribute("value")
    broken = original.replace('f       = "-rho*rho_x - (1', 'f       = "-rho*rho_x -* (1')
    assert broken != original
    browser.execute_script("arguments[0].value = arguments[1]", editor, broken.rstrip("\n"))
    # Typed, as a user would: the last character, which sends the input event.
    editor.send_keys("\n")
    WebDriverWait(browser, 30).until(lambda d: d.find_element(By.ID, "error-message").is_displayed())
    message = text(browser, "#error-message")
    assert "pde.f" in message, message
    line = 1 + broken.split("\n").index(next(l for l in broken.split("\n") if l.startswith("f ")))
    assert message.startswith(f"line {line}:"), message
    err = browser.find_element(By.CSS_SELECTOR, "#gutter .err")
    assert err.get_attribute("textContent") == str(line)


def test_a_2d_run_draws_the_heat_maps(server, browser):
    browser.get(server + "?file=transport_periodic_2d.kpde&run=1")
    assert wait_status(browser) == "done"
    assert text(browser, "#linf-error") == cli_linf("problems/transport_periodic_2d.kpde")
    assert browser.find_element(By.ID, "heatmap").is_displayed()
    assert browser.find_element(By.ID, "errmap").is_displayed()
    # The heat map is drawn: many distinct colours in its plot area.
    colours = browser.execute_script(
        """const c = document.getElementById('heatmap').getContext('2d');
           const d = c.getImageData(60, 20, 300, 300).data; const s = new Set();
           for (let i = 0; i < d.length; i += 4) s.add(d[i] << 16 | d[i + 1] << 8 | d[i + 2]);
           return s.size;"""
    )
    assert colours > 50, colours
    SHOTS.mkdir(parents=True, exist_ok=True)
    browser.save_screenshot(str(SHOTS / "playground-2d.png"))


def test_a_warning_is_listed_with_its_kind(server, browser):
    with tempfile.TemporaryDirectory() as d:
        subprocess.run([BIN, "new", "drift", "--dim", "1"], cwd=d, check=True, capture_output=True)
        problem = (pathlib.Path(d) / "drift.kpde").read_text()
    browser.get(f"{server}?t_end=4&run=1#problem={b64url(problem)}")
    assert wait_status(browser) == "done"
    items = browser.find_elements(By.CSS_SELECTOR, "#warnings li")
    assert items and items[0].get_attribute("data-kind") == "edge"
    assert "t = " in items[0].text
