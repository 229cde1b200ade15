#!/usr/bin/env python3
"""The operator console in a real browser (headless Chromium over Selenium).

    console_browser.py URL OUTDIR         the checks below; screenshots into OUTDIR
    console_browser.py URL --shot FILE    one 1280x900 screenshot of the page

Against a running `tandem run --sim` with its console at URL, the checks:

1. the page loads and stream frames arrive (`window.tandemConsole.frames`);
2. two screenshots of the plots 1 s apart differ (the plots update);
3. k_low 123 for RH alone (k_high and f_cut as the page shows them), Apply:
   the answer is shown in green and /api/status has RH at 123, the other
   joints unchanged;
4. k_low -5, Apply: the refusal is shown in red and names k_low; nothing
   changed;
5. the e-stop: the time from the click until `canio-state` shows `safe` is
   measured on the page's clock; /api/status says `canio` is `safe`;
6. resume: `canio-state` leaves `safe` (and /api/status agrees);
7. no script error on the page.

Prints one JSON line of results and exits 0 when every check held; else one
line naming the failed check (the partial results go to stderr) and exits 1.
Full-page screenshots of each step are saved into OUTDIR.
"""

import argparse
import base64
import json
import struct
import sys
import time
import urllib.request
from pathlib import Path

from selenium import webdriver
from selenium.common.exceptions import TimeoutException, WebDriverException
from selenium.webdriver.chrome.options import Options
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import WebDriverWait

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
WIDTH, HEIGHT = 1280, 900
JOINT = "RH"
K_LOW = 123
K_LOW_INVALID = -5
# Generous: the machines running this are small and busy; no bound on time
# is judged, only that each thing happens.
LOAD_S = 30
ANSWER_S = 15


class Failed(Exception):
    """A check that did not hold; its message is the one-line reason."""


def browser():
    opts = Options()
    opts.binary_location = CHROMIUM
    for a in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        f"--window-size={WIDTH},{HEIGHT}",
        "--hide-scrollbars",
        "--disable-dev-shm-usage",
        "--no-first-run",
        "--disable-extensions",
    ):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=opts)
    # The viewport is exactly WIDTH x HEIGHT, whatever the window's frame.
    driver.execute_cdp_cmd(
        "Emulation.setDeviceMetricsOverride",
        {"width": WIDTH, "height": HEIGHT, "deviceScaleFactor": 1, "mobile": False},
    )
    driver.set_script_timeout(30)
    return driver


def api(url, path):
    with urllib.request.urlopen(url.rstrip("/") + path, timeout=10) as r:
        return json.loads(r.read())


def wait(driver, seconds, what, cond):
    """Waits until cond(driver) is truthy; its value. Fails naming `what`."""
    try:
        return WebDriverWait(driver, seconds, poll_frequency=0.02).until(lambda d: cond(d))
    except TimeoutException:
        raise Failed(f"{what} within {seconds} s") from None


def js(driver, script, *args):
    return driver.execute_script(script, *args)


def text_of(driver, id_):
    return js(driver, "return document.getElementById(arguments[0]).textContent;", id_)


def png_size(png):
    if png[:8] != b"\x89PNG\r\n\x1a\n":
        raise Failed("a screenshot is not a PNG")
    return struct.unpack(">II", png[16:24])


def full_page(driver, path):
    """A screenshot of the whole page, not only the viewport (from the top,
    so the sticky header is drawn where it belongs)."""
    js(driver, "window.scrollTo(0, 0);")
    time.sleep(0.1)
    w, h = js(
        driver,
        "const e = document.documentElement;"
        "return [Math.max(e.scrollWidth, e.clientWidth), Math.max(e.scrollHeight, e.clientHeight)];",
    )
    shot = driver.execute_cdp_cmd(
        "Page.captureScreenshot",
        {
            "format": "png",
            "captureBeyondViewport": True,
            "clip": {"x": 0, "y": 0, "width": w, "height": h, "scale": 1},
        },
    )
    Path(path).write_bytes(base64.b64decode(shot["data"]))


# Decodes two PNGs with the browser's own decoder (no imaging package needed)
# and counts the pixels that differ in any channel.
PIXEL_DIFF_JS = """
const [a64, b64, done] = arguments;
const load = (b) => new Promise((ok, bad) => {
  const img = new Image();
  img.onload = () => ok(img);
  img.onerror = () => bad(new Error("undecodable PNG"));
  img.src = "data:image/png;base64," + b;
});
const pixels = (img) => {
  const c = document.createElement("canvas");
  c.width = img.naturalWidth; c.height = img.naturalHeight;
  const g = c.getContext("2d");
  g.drawImage(img, 0, 0);
  return g.getImageData(0, 0, c.width, c.height).data;
};
Promise.all([load(a64), load(b64)]).then(([a, b]) => {
  if (a.naturalWidth !== b.naturalWidth || a.naturalHeight !== b.naturalHeight) {
    done({ error: `sizes differ: ${a.naturalWidth}x${a.naturalHeight} vs ${b.naturalWidth}x${b.naturalHeight}` });
    return;
  }
  const pa = pixels(a), pb = pixels(b);
  let n = 0;
  for (let i = 0; i < pa.length; i += 4) {
    if (pa[i] !== pb[i] || pa[i + 1] !== pb[i + 1] || pa[i + 2] !== pb[i + 2] || pa[i + 3] !== pb[i + 3]) n++;
  }
  done({ changed: n, total: pa.length / 4, width: a.naturalWidth, height: a.naturalHeight });
}, (e) => done({ error: String(e) }));
"""


def rgb(css):
    """(r, g, b) of a computed CSS colour `rgb(r, g, b)` / `rgba(...)`."""
    inner = css[css.index("(") + 1 : css.index(")")]
    return tuple(float(v) for v in inner.split(",")[:3])


def message(driver):
    return js(
        driver,
        "const m = document.getElementById('message');"
        "return {text: m.textContent, cls: m.className, color: getComputedStyle(m).color};",
    )


def wait_message(driver, cls, what):
    """Waits for the answer in the message line (cleared before the
    command); fails unless it carries class `cls`, naming what it says."""
    m = wait(driver, ANSWER_S, f"{what}: no answer shown", lambda d: (m := message(d))["text"] != "" and m)
    if m["cls"] != cls:
        raise Failed(f"{what}: the page shows {m['cls'] or 'an unmarked'} answer, not {cls}: {m['text']}")
    return m


def clear_message(driver):
    js(driver, "const m = document.getElementById('message'); m.textContent = ''; m.className = '';")


def type_into(driver, id_, value):
    el = driver.find_element(By.ID, id_)
    el.clear()
    el.send_keys(str(value))


def open_page(driver, url):
    driver.get(url)
    wait(
        driver,
        LOAD_S,
        "no stream frames and status arrived on the page",
        lambda d: js(
            d,
            "const c = window.tandemConsole;"
            "return c && c.frames >= 5 && c.lastStatus && c.lastStatus.canio != null;",
        ),
    )


def shot(url, file, settle):
    driver = browser()
    try:
        open_page(driver, url)
        time.sleep(settle)
        driver.save_screenshot(str(file))
        w, h = png_size(Path(file).read_bytes())
        if (w, h) != (WIDTH, HEIGHT):
            raise Failed(f"the screenshot is {w}x{h}, not {WIDTH}x{HEIGHT}")
    finally:
        driver.quit()
    print(json.dumps({"shot": str(file), "width": w, "height": h}))


def checks(url, out, r):
    out.mkdir(parents=True, exist_ok=True)
    driver = browser()
    failed = None
    try:
        run_checks(driver, url, out, r)
    except Failed as e:
        failed = e
    finally:
        try:
            logs = driver.get_log("browser")
        except WebDriverException:
            logs = []
        driver.quit()
    # A refused command is an HTTP 422, which Chromium logs as a failed
    # resource ("network"): expected. Script errors are not.
    errors = [e["message"] for e in logs if e.get("level") == "SEVERE" and e.get("source") != "network"]
    r["page_errors"] = errors
    first = errors[0] if errors else ""
    if len(first) > 400:
        first = f"{first[:200]} … {first[-200:]}"
    if failed:
        raise Failed(f"{failed}; the page logged: {first}" if errors else str(failed)) from None
    if errors:
        raise Failed(f"the page logged {len(errors)} script errors, the first: {first}")


def run_checks(driver, url, out, r):
    t0 = time.monotonic()
    open_page(driver, url)
    r["load_s"] = round(time.monotonic() - t0, 2)
    config = api(url, "/api/config")
    joints = [j["abbr"] for j in config["joints"]]
    ji = joints.index(JOINT)
    full_page(driver, out / "1-loaded.png")

    # -- the plots update
    plots = driver.find_element(By.ID, "plots")
    f0 = js(driver, "return window.tandemConsole.frames;")
    a = plots.screenshot_as_png
    (out / "plots-a.png").write_bytes(a)
    time.sleep(1.0)
    b = plots.screenshot_as_png
    (out / "plots-b.png").write_bytes(b)
    r["frames_in_1s"] = js(driver, "return window.tandemConsole.frames;") - f0
    d = driver.execute_async_script(
        PIXEL_DIFF_JS, base64.b64encode(a).decode(), base64.b64encode(b).decode()
    )
    if "error" in d:
        raise Failed(f"cannot compare the plots' screenshots: {d['error']}")
    r["plots_size"] = [d["width"], d["height"]]
    r["pixels_changed"] = d["changed"]
    r["plots_changed"] = d["changed"] > 0
    if r["frames_in_1s"] <= 0:
        raise Failed("no stream frame arrived in the second between the plots' screenshots")
    if not r["plots_changed"]:
        raise Failed(f"the plots did not change in 1 s ({r['frames_in_1s']} frames arrived)")

    # -- impedance: only JOINT ticked, k_low set, the rest as shown
    for j in joints:
        box = driver.find_element(By.ID, f"joint-{j}")
        if box.is_selected() != (j == JOINT):
            box.click()
    wait(
        driver,
        ANSWER_S,
        "the impedance inputs were not filled with the applied values",
        lambda d: all(d.find_element(By.ID, n).get_attribute("value") != "" for n in ("k_low", "k_high", "f_cut")),
    )
    before = api(url, "/api/status")["impedance"]
    shown = {n: float(driver.find_element(By.ID, n).get_attribute("value")) for n in ("k_high", "f_cut")}
    if shown != {"k_high": before[ji]["k_high"], "f_cut": before[ji]["f_cut"]}:
        raise Failed(f"the inputs show {shown}, not {JOINT}'s applied {before[ji]}")
    type_into(driver, "k_low", K_LOW)
    clear_message(driver)
    driver.find_element(By.ID, "apply-impedance").click()
    m = wait_message(driver, "ok", "Apply")
    r["apply_message"] = m["text"]
    cr, cg, cb = rgb(m["color"])
    if not (cg > cr and cg > cb):
        raise Failed(f"the success message is not green ({m['color']}): {m['text']}")
    if f"k_low {K_LOW}" not in m["text"]:
        raise Failed(f"the success message does not name k_low {K_LOW}: {m['text']}")
    want = [dict(p) for p in before]
    want[ji] = {"k_low": K_LOW, **shown}
    got = wait(
        driver,
        ANSWER_S,
        f"/api/status never had {JOINT} at k_low {K_LOW}",
        lambda d: (imp := api(url, "/api/status")["impedance"])[ji]["k_low"] == K_LOW and imp,
    )
    if got != want:
        raise Failed(f"after Apply the impedance is {got}, expected {want}")
    wait(
        driver,
        ANSWER_S,
        f"the page's applied values of {JOINT} never showed {K_LOW}",
        lambda d: text_of(d, f"cur-{JOINT}").startswith(f"{K_LOW} /"),
    )
    r["impedance_sent"] = {"joint": JOINT, "k_low": K_LOW, **shown}
    r["impedance_applied"] = True
    full_page(driver, out / "2-applied.png")

    # -- an invalid value is refused by name
    type_into(driver, "k_low", K_LOW_INVALID)
    clear_message(driver)
    driver.find_element(By.ID, "apply-impedance").click()
    m = wait_message(driver, "error", f"Apply of k_low {K_LOW_INVALID}")
    r["refusal_message"] = m["text"]
    cr, cg, cb = rgb(m["color"])
    if not (cr > cg and cr > cb):
        raise Failed(f"the refusal is not red ({m['color']}): {m['text']}")
    if "k_low" not in m["text"]:
        raise Failed(f"the refusal does not name k_low: {m['text']}")
    time.sleep(0.5)
    after = api(url, "/api/status")["impedance"]
    if after != want:
        raise Failed(f"the refused value changed the impedance: {after}")
    r["refusal_shown"] = True
    full_page(driver, out / "3-refused.png")

    # -- e-stop, timed on the page's clock from the press to `safe`
    if text_of(driver, "canio-state") == "safe":
        raise Failed("can-io was already in its safe state before the e-stop")
    js(
        driver,
        """
        const t = window.__estop = { down: null, answer: null, safe: null };
        document.addEventListener("pointerdown", (e) => {
          if (e.target.closest && e.target.closest("#estop") && t.down === null) t.down = performance.now();
        }, true);
        const st = document.getElementById("canio-state");
        new MutationObserver((_, obs) => {
          if (st.textContent === "safe" && t.safe === null) { t.safe = performance.now(); obs.disconnect(); }
        }).observe(st, { childList: true, characterData: true, subtree: true });
        const msg = document.getElementById("message");
        new MutationObserver((_, obs) => {
          if (msg.textContent !== "" && t.answer === null) { t.answer = performance.now(); obs.disconnect(); }
        }).observe(msg, { childList: true, characterData: true, subtree: true });
        """,
    )
    clear_message(driver)
    w0 = time.monotonic()
    driver.find_element(By.ID, "estop").click()
    wait(driver, ANSWER_S, "canio-state never showed safe after the e-stop", lambda d: text_of(d, "canio-state") == "safe")
    wall_ms = (time.monotonic() - w0) * 1000
    t = js(driver, "return window.__estop;")
    if t["down"] is None or t["safe"] is None:
        raise Failed(f"the e-stop's press or the safe state was not seen on the page: {t}")
    r["estop_click_to_safe_ms"] = round(t["safe"] - t["down"], 1)
    r["estop_click_to_safe_wall_ms"] = round(wall_ms, 1)
    m = wait_message(driver, "ok", "the e-stop")
    r["estop_message"] = m["text"]
    t = js(driver, "return window.__estop;")
    if t["answer"] is not None:
        r["estop_click_to_answer_ms"] = round(t["answer"] - t["down"], 1)
    status = api(url, "/api/status")
    if status["canio"] != "safe" or status["safe"] is not True:
        raise Failed(f"/api/status after the e-stop: canio {status['canio']}, safe {status['safe']}")
    if not js(driver, "return document.body.classList.contains('safe');"):
        raise Failed("the page does not mark the safe state (body.safe)")
    r["estop_safe"] = True
    full_page(driver, out / "4-estop.png")

    # -- resume
    clear_message(driver)
    driver.find_element(By.ID, "resume").click()
    m = wait_message(driver, "ok", "Resume")
    r["resume_message"] = m["text"]
    wait(driver, ANSWER_S, "canio-state stayed safe after Resume", lambda d: text_of(d, "canio-state") not in ("safe", ""))
    r["canio_after_resume"] = text_of(driver, "canio-state")
    status = api(url, "/api/status")
    if status["canio"] == "safe":
        raise Failed("the page left safe but /api/status still says canio safe")
    r["resumed"] = True
    time.sleep(0.5)
    full_page(driver, out / "5-resumed.png")


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("url", help="the console's page, e.g. http://127.0.0.1:8080/")
    p.add_argument("outdir", nargs="?", help="where the screenshots go")
    p.add_argument("--shot", metavar="FILE", help=f"only one {WIDTH}x{HEIGHT} screenshot of the page into FILE")
    p.add_argument("--settle", type=float, default=3.0, help="seconds on the page before --shot (default 3)")
    a = p.parse_args()
    results = {}
    try:
        if a.shot:
            shot(a.url, a.shot, a.settle)
            return 0
        if not a.outdir:
            p.error("give OUTDIR (or --shot FILE)")
        checks(a.url, Path(a.outdir), results)
    except Failed as e:
        print(json.dumps(results), file=sys.stderr)
        print("console_browser: " + " ".join(str(e).split()))
        return 1
    except WebDriverException as e:
        print(json.dumps(results), file=sys.stderr)
        print(f"console_browser: the browser failed: {e.msg or e}".splitlines()[0])
        return 1
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
