#!/usr/bin/python3
"""The web page in real headless Chromium, against `capwatch serve` over a
database and exports that `capwatch simulate` + `capwatch replay` made.

Checks that the page loads, that the bed summary matches the API and a count
made here from the mushrooms themselves, that the latest overlay shows with
one clickable outline per cap coloured by its state, that the size
histogram holds every cap on the bed, that clicking a cap draws its growth
chart with exactly the points of its history, that the harvest list matches
the API and sorts by a clicked column, that the scans and gaps tables match
the API, that a phone-wide window needs no horizontal scroll, and that a
token-protected API makes the page ask for the token. Screenshots at a
desktop's and a phone's width go to BUILD_DIR/web-desktop.png and
BUILD_DIR/web-phone.png for a person to look at.

Usage: page_test.py BUILD_DIR [--report]
  --report: no checks; the page's load time over full-size scans, median of 5
Exit 77 (skipped) where Chromium, its driver or Selenium is not installed.
"""
import json
import os
import re
import shutil
import subprocess
import sqlite3
import sys
import tempfile
import time
import urllib.request

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "support"))
from script_checks import check, fail  # noqa: E402

SKIP = 77
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
if not (os.path.exists(CHROMEDRIVER) and os.path.exists(CHROMIUM)):
    print("skipped: Debian's chromium and chromium-driver are not installed (.ci/install-deps browser)")
    sys.exit(SKIP)
try:
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.actions.action_builder import ActionBuilder
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait
except ImportError:
    print("skipped: python3-selenium is not installed (.ci/install-deps browser)")
    sys.exit(SKIP)

# The quarter-resolution camera the C++ tests use too: a scan in about a
# second, with the ZED's field of view.
with open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "support", "small_camera.yaml")) as f:
    SMALL_CAMERA = f.read() + "api:\n  requests_per_s: 1000.0   # the test asks for every cap's history\n"


class Served:
    """`capwatch serve` on a free port, stopped on exit."""

    def __init__(self, build, config, work):
        self.proc = subprocess.Popen(
            [os.path.join(build, "capwatch"), "serve", "--config", config, "--db", os.path.join(work, "growth.db"),
             "--export", os.path.join(work, "exports"), "--port", "0"],
            stdout=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        match = re.search(r"http://127\.0\.0\.1:(\d+)/", line)
        check(match is not None, "capwatch serve printed no address: %r" % line)
        self.base = "http://127.0.0.1:%s" % match.group(1)

    def get(self, path, token=None):
        request = urllib.request.Request(self.base + path)
        if token:
            request.add_header("Authorization", "Bearer " + token)
        with urllib.request.urlopen(request, timeout=10) as r:
            return json.loads(r.read())

    def close(self):
        self.proc.terminate()
        self.proc.wait(timeout=10)


def browser():
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu", "--window-size=1400,1600"):
        options.add_argument(arg)
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)


def wait_loaded(driver, seconds=20):
    try:
        WebDriverWait(driver, seconds).until(
            lambda d: d.execute_script("return document.body.dataset.loaded === 'yes'"))
    except Exception:
        fail("the page did not finish loading; #error says: %r" %
             driver.execute_script("return document.getElementById('error').textContent"))


def make_state(build, work, full_size=False):
    config = os.path.join(work, "small.yaml")
    with open(config, "w") as f:
        # The load-time report runs on the ZED's full 1280x720 frames, so its
        # overlay is the size a rig serves.
        f.write("api:\n  requests_per_s: 1000.0\n" if full_size else SMALL_CAMERA)
    run = lambda *args: subprocess.run([os.path.join(build, "capwatch"), *args, "--config", config], check=True,
                                       stdout=subprocess.DEVNULL)
    # Late in the flush, so that some caps have reached picking size.
    run("simulate", "--out", os.path.join(work, "capture"), "--scans", "5", "--start-h", "60", "--seed", "7")
    run("replay", os.path.join(work, "capture"), "--db", os.path.join(work, "growth.db"), "--export",
        os.path.join(work, "exports"))
    # A replay leaves no gaps: two as capwatchd records them, a missed slot
    # and a span the daemon was not running.
    with sqlite3.connect(os.path.join(work, "growth.db")) as db:
        db.execute("INSERT INTO gaps (slot_at, slot_s, reason) VALUES (?, ?, ?)",
                   ("2025-03-18T08:20:00Z", 1742286000.0, "scan 000002 was still running"))
        db.execute("INSERT INTO gaps (slot_at, slot_s, reason, ended_at, ended_s) VALUES (?, ?, ?, ?, ?)",
                   ("2025-03-18T08:31:07Z", 1742286667.0, "daemon not running (no clean stop: killed, crashed or "
                    "power lost)", "2025-03-18T08:44:52Z", 1742287492.0))
    return config


def check_page(driver, served):
    started = time.monotonic()
    driver.get(served.base + "/")
    wait_loaded(driver)
    load_ms = driver.execute_script("return Number(document.body.dataset.loadedMs)")
    print("page loaded (overlay and all tables) in %.0f ms, %.0f ms wall" % (load_ms, 1000 * (time.monotonic() - started)))
    check(driver.find_element(By.ID, "error").text == "", "the page shows an error")

    # The overlay: the newest scan with one, every cap outlined.
    scans = served.get("/api/v1/scans?limit=20")
    latest = next(s for s in scans if s["status"] != "failed")
    exported = served.get("/api/v1/scans/%s/scan.json" % latest["scan_id"])
    img = driver.find_element(By.ID, "overlay")
    check(img.get_attribute("data-scan") == latest["scan_id"],
          "overlay shows scan %s, not the latest %s" % (img.get_attribute("data-scan"), latest["scan_id"]))
    natural = driver.execute_script("const i = arguments[0]; return [i.naturalWidth, i.naturalHeight]", img)
    check(natural[0] > 100 and natural[1] > 100, "the overlay image did not decode: %s" % natural)
    polygons = driver.find_elements(By.CSS_SELECTOR, "#caps polygon")
    ids = sorted(int(p.get_attribute("data-id")) for p in polygons)
    check(ids == sorted(m["id"] for m in exported["mushrooms"]),
          "%d outlines for %d caps in scan.json" % (len(ids), len(exported["mushrooms"])))
    check(len(ids) >= 20, "only %d caps on the overlay" % len(ids))

    # The summary: the API's, and the API's own from the mushroom lists.
    summary = served.get("/api/v1/summary")
    ready = served.get("/api/v1/mushrooms?state=ready&limit=5000")
    growing = served.get("/api/v1/mushrooms?state=growing&limit=5000")
    lost = served.get("/api/v1/mushrooms?state=lost&limit=5000")
    soon = lambda m, h: m["hours_to_ready"] is not None and m["hours_to_ready"] <= h
    check(summary["caps_on_bed"] == len(ready) + len(growing), "caps on the bed %s, lists %d + %d" %
          (summary["caps_on_bed"], len(ready), len(growing)))
    check(summary["ready_now"] == len(ready) and summary["lost"] == len(lost), "ready or lost differ: %s" % summary)
    check(summary["ready_within_24h"] == sum(soon(m, 24) for m in growing), "ready within 24 h differs")
    check(summary["ready_within_12h"] == sum(soon(m, 12) for m in growing), "ready within 12 h differs")
    check(0 < summary["ready_within_24h"] and summary["ready_now"] > 0, "the test bed has nothing ready or soon")
    shown = {v.get_attribute("data-key"): v.text for v in driver.find_elements(By.CSS_SELECTOR, "#summary .value")}
    for key in ("caps_on_bed", "ready_now", "ready_within_12h", "ready_within_24h", "harvested_today", "lost"):
        check(shown.get(key) == str(summary[key]), "summary %s: page %r, API %s" % (key, shown.get(key), summary[key]))

    # Colours: ready, ready within 24 h, growing, from each cap's figures.
    by_id = {m["id"]: m for m in ready + growing}
    want_class = lambda i: ("ready" if by_id[i]["state"] == "ready" else "soon" if soon(by_id[i], 24) else "growing") \
        if i in by_id else "growing"
    classes = {int(p.get_attribute("data-id")): p.get_attribute("class") for p in polygons}
    wrong = [(i, c, want_class(i)) for i, c in classes.items() if c != want_class(i)]
    check(not wrong, "caps coloured wrong (id, page, want): %s" % wrong[:5])
    check({"ready", "soon", "growing"} <= set(classes.values()), "not every state on the overlay: %s" %
          set(classes.values()))
    fills = {c: driver.execute_script("return getComputedStyle(document.querySelector('#caps polygon.' + arguments[0]))"
                                      ".stroke", c) for c in ("ready", "soon", "growing")}
    check(len(set(fills.values())) == 3, "the three states are not three colours: %s" % fills)
    check(len(driver.find_elements(By.CSS_SELECTOR, ".legend i")) == 3, "no legend of the three states")

    # The size histogram: the API's bins, every cap on the bed in one, the
    # bins at picking size marked.
    bars = driver.find_elements(By.CSS_SELECTOR, "#sizes rect")
    bins = summary["diameter_histogram"]
    check([int(b.get_attribute("data-caps")) for b in bars] == [b["caps"] for b in bins], "histogram differs from API")
    check(sum(b["caps"] for b in bins) == summary["caps_on_bed"], "the histogram does not hold every cap on the bed")
    diameters = [m["diameter_mm"] for m in ready + growing]
    for b in bins:
        check(b["caps"] == sum(b["from_mm"] <= d < b["to_mm"] for d in diameters), "bin %s: %d caps, counted %d" %
              (b, b["caps"], sum(b["from_mm"] <= d < b["to_mm"] for d in diameters)))
    picking = [float(b.get_attribute("data-from")) for b in bars if "picking" in (b.get_attribute("class") or "")]
    check(picking and min(picking) >= summary["target_diameter_mm"] - 1e-9, "picking-size bins not marked: %s" % picking)

    # Click a long-tracked cap at its centre, with a real mouse event.
    histories = {m["id"]: served.get("/api/v1/mushrooms/%d/history" % m["id"]) for m in exported["mushrooms"]}
    raster = exported["raster"]
    target = None
    for cap in sorted(exported["mushrooms"], key=lambda m: -len(histories[m["id"]]["observations"])):
        u = (cap["x_mm"] - raster["x0_mm"]) / raster["mm_per_px_x"] - 0.5
        v = (cap["y_mm"] - raster["y0_mm"]) / raster["mm_per_px_y"] - 0.5
        # Scroll that overlay pixel to the middle of the window (the bed is
        # taller than the window at the page's width), then its client
        # coordinates and what lies on top there.
        hit = driver.execute_script("""
            const img = arguments[0];
            let r = img.getBoundingClientRect();
            window.scrollBy(0, r.top + arguments[2] * r.height / img.naturalHeight - window.innerHeight / 2);
            r = img.getBoundingClientRect();
            const x = r.left + arguments[1] * r.width / img.naturalWidth, y = r.top + arguments[2] * r.height / img.naturalHeight;
            const e = document.elementFromPoint(x, y);
            return [x, y, e && e.dataset ? e.dataset.id : null];""", img, u, v)
        if hit[2] == str(cap["id"]):
            target = (cap["id"], hit[0], hit[1])
            break
    check(target is not None, "no cap centre is clickable on the overlay")
    cap_id, x, y = target
    click = ActionBuilder(driver)
    click.pointer_action.move_to_location(int(round(x)), int(round(y)))
    click.pointer_action.click()
    click.perform()
    WebDriverWait(driver, 10).until(
        lambda d: d.find_element(By.ID, "chart-box").get_attribute("data-id") == str(cap_id))
    check_chart(driver, cap_id, histories[cap_id])
    selected = driver.find_elements(By.CSS_SELECTOR, "#caps polygon.selected")
    check([p.get_attribute("data-id") for p in selected] == [str(cap_id)], "the clicked cap is not the one marked")

    # The harvest list: the API's ready caps, and a row click shows that cap.
    harvest = served.get("/api/v1/harvest")["ready"]
    rows = driver.find_elements(By.CSS_SELECTOR, "#harvest tbody tr")
    check([r.get_attribute("data-id") for r in rows] == [str(m["id"]) for m in harvest],
          "harvest list on the page differs from /api/v1/harvest")
    check(len(harvest) > 0, "no ready caps late in the flush: the test's scenario is wrong")
    pick = harvest[-1]["id"]
    rows[-1].click()
    WebDriverWait(driver, 10).until(lambda d: d.find_element(By.ID, "chart-box").get_attribute("data-id") == str(pick))
    check_chart(driver, pick, served.get("/api/v1/mushrooms/%d/history" % pick))
    check(driver.find_element(By.ID, "verdict").text.startswith("ready:"), "a ready cap's verdict is not 'ready'")

    # Sortable: by diameter, then reversed.
    header = driver.find_element(By.CSS_SELECTOR, "#harvest th[data-key='diameter_mm']")
    for direction in (1, -1):
        header.click()
        got = [r.get_attribute("data-id") for r in driver.find_elements(By.CSS_SELECTOR, "#harvest tbody tr")]
        want = [str(m["id"]) for m in sorted(harvest, key=lambda m: direction * m["diameter_mm"])]
        values = sorted(m["diameter_mm"] for m in harvest)
        check(len(set(values)) < len(values) or got == want, "harvest sorted by diameter (%d): %s, want %s" %
              (direction, got, want))
        by_row = [by_id.get(int(i), {}).get("diameter_mm") for i in got]
        check(all(direction * (a - b) <= 0 for a, b in zip(by_row, by_row[1:])), "not sorted: %s" % by_row)

    # The gaps the daemon left: the API's, newest first.
    gaps = served.get("/api/v1/gaps?limit=10")
    cells = [[c.text for c in r.find_elements(By.TAG_NAME, "td")] for r in driver.find_elements(By.CSS_SELECTOR, "#gaps tbody tr")]
    want = [[g["slot_at"] + " to " + g["ended_at"] if g.get("ended_at") else g["slot_at"], g["reason"]] for g in gaps]
    check(cells == want, "gaps table %s, API %s" % (cells, gaps))
    check(len(cells) == 2 and cells[0][0] == "2025-03-18T08:31:07Z to 2025-03-18T08:44:52Z",
          "the daemon's downtime is not shown as a span: %s" % cells)

    # The last scans with their outcomes.
    cells = [[c.text for c in r.find_elements(By.TAG_NAME, "td")[:4]]
             for r in driver.find_elements(By.CSS_SELECTOR, "#scans tbody tr")]
    check(cells == [[s["scan_id"], s["started_at"], s["status"], str(s["mushrooms"])] for s in scans],
          "scans table %s differs from /api/v1/scans %s" % (cells, scans))
    return load_ms


def check_chart(driver, cap_id, history):
    observations = history["observations"]
    check(len(observations) >= 2, "cap %d has %d observations" % (cap_id, len(observations)))
    for series in ("diameter", "height"):
        points = driver.find_elements(By.CSS_SELECTOR, "#chart circle[data-series='%s']" % series)
        got = [(p.get_attribute("data-scan"), float(p.get_attribute("data-mm"))) for p in points]
        want = [(o["scan_id"], o[series + "_mm"]) for o in observations]
        check(len(got) == len(want) and all(g[0] == w[0] and abs(g[1] - w[1]) < 1e-6 for g, w in zip(got, want)),
              "cap %d %s points %s, history %s" % (cap_id, series, got, want))
    # Points stand where their values are: a bigger diameter is drawn higher.
    cy = [float(p.get_attribute("cy")) for p in driver.find_elements(By.CSS_SELECTOR, "#chart circle[data-series='diameter']")]
    d = [o["diameter_mm"] for o in observations]
    check(all((d[i] - d[j]) * (cy[j] - cy[i]) >= 0 for i in range(len(d)) for j in range(len(d))),
          "diameter points are not ordered by value")
    check(len(driver.find_elements(By.CSS_SELECTOR, "#chart line.target")) == 1, "readiness target not marked")
    title = driver.find_element(By.ID, "chart-title").text
    check(title.startswith("Mushroom #%d:" % cap_id), "chart title %r" % title)


def check_widths(driver, served, build):
    """The page at a desktop's and a phone's width: the bed uses the page's
    width, nothing needs a horizontal scroll, and a screenshot of each."""
    for name, width, height in (("desktop", 1400, 1600), ("phone", 390, 2400)):
        driver.set_window_size(width, height)
        driver.get(served.base + "/")
        wait_loaded(driver)
        inner = driver.execute_script("return document.documentElement.clientWidth")
        scroll = driver.execute_script("return document.documentElement.scrollWidth")
        check(scroll <= inner, "%s (%d px): the page scrolls sideways, %d px wide" % (name, width, scroll))
        for table in ("harvest", "scans"):
            w = driver.execute_script("const t = document.getElementById(arguments[0]);"
                                      "return [t.scrollWidth, t.parentElement.clientWidth]", table)
            check(w[0] <= w[1] + 1, "%s: the %s table is %d px in %d" % (name, table, w[0], w[1]))
        # The overlay fills its section; on a phone that is the page's width,
        # on a desktop the bed's column beside the lists, with no white
        # space beside them.
        bed, box, right = driver.execute_script(
            "const b = document.getElementById('bed-box'), cs = getComputedStyle(b);"
            "const h = document.getElementById('harvest').closest('section').getBoundingClientRect();"
            "return [document.getElementById('overlay').getBoundingClientRect().width,"
            " b.clientWidth - parseFloat(cs.paddingLeft) - parseFloat(cs.paddingRight), h.right]")
        check(bed >= box - 1, "%s: the overlay takes %.0f of its section's %.0f px" % (name, bed, box))
        check(bed >= (0.85 if width < 600 else 0.5) * inner, "%s: the overlay takes %.0f of %d px" % (name, bed, inner))
        check(right >= 0.95 * inner, "%s: white space right of the lists (they end at %.0f of %d px)" %
              (name, right, inner))
        path = os.path.join(build, "web-%s.png" % name)
        driver.save_screenshot(path)
        check(os.path.getsize(path) > 10000, "empty screenshot " + path)
        print("screenshot: " + path)
    driver.set_window_size(1400, 1600)


def check_token(driver, build, work):
    config = os.path.join(work, "token.yaml")
    with open(os.path.join(work, "small.yaml")) as f, open(config, "w") as out:
        out.write(f.read() + "  token: s3cret-token\n")
    served = Served(build, config, work)
    try:
        driver.get(served.base + "/")
        WebDriverWait(driver, 10).until(lambda d: d.find_element(By.ID, "login").is_displayed())
        check("token" in driver.find_element(By.ID, "error").text, "no word of the token on a 401")
        driver.find_element(By.ID, "token").send_keys("s3cret-token\n")
        wait_loaded(driver)
        check(len(driver.find_elements(By.CSS_SELECTOR, "#caps polygon")) >= 20, "no outlines with the token")
    finally:
        served.close()


def main():
    build = os.path.abspath(sys.argv[1])
    report = "--report" in sys.argv[2:]
    work = tempfile.mkdtemp(prefix="capwatch-page-")
    driver = None
    served = None
    try:
        config = make_state(build, work, full_size=report)
        served = Served(build, config, work)
        driver = browser()
        if report:
            runs = []
            for _ in range(5):
                driver.get("about:blank")
                driver.get(served.base + "/")
                wait_loaded(driver)
                runs.append(driver.execute_script("return Number(document.body.dataset.loadedMs)"))
            runs.sort()
            print("web page load (overlay, outlines, tables), 5 runs: median %.0f ms (min %.0f, max %.0f)" %
                  (runs[2], runs[0], runs[-1]))
            return
        check_page(driver, served)
        check_widths(driver, served, build)
        served.close()
        served = None
        check_token(driver, build, work)
        print("ok: page, summary, coloured overlay, size histogram, cap click and chart, sortable harvest list, scans, "
              "gaps, two widths, token prompt")
    finally:
        if driver:
            driver.quit()
        if served:
            served.close()
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
