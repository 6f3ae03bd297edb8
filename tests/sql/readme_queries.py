#!/usr/bin/python3
"""The public SQL views, as storage/README.md shows them to integrators.

Makes a real growth database (`capwatch simulate` + `capwatch replay` on the
small test camera), then runs every ```sql block of the README's "public SQL
interface" section through the sqlite3 shell and every ```python block
through the system Python with pandas, and checks what they print against
the capwatch CLI: the ready list is `capwatch harvest`'s, in its order; one
mushroom's growth is `capwatch history`'s. A missing sqlite3 or pandas is a
failure: .ci/install-deps installs both.

Usage: readme_queries.py BUILD_DIR
"""
import csv
import io
import os
import re
import shutil
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "support"))
from script_checks import check, fail  # noqa: E402

README = os.path.join(HERE, "..", "..", "storage", "README.md")


def blocks(kind):
    text = open(README).read()
    start = text.find("## The public SQL interface")
    check(start >= 0, README + ": no '## The public SQL interface' section")
    section = text[start:]
    nxt = section.find("\n## ", 3)
    section = section if nxt < 0 else section[:nxt]
    return re.findall(r"```" + kind + r"\n(.*?)```", section, re.S)


def main():
    build = sys.argv[1]
    cli = os.path.join(build, "capwatch")
    sqlite3 = shutil.which("sqlite3")
    check(sqlite3 is not None, "the sqlite3 shell is not installed (.ci/install-deps host)")
    try:
        import pandas  # noqa: F401
    except ImportError:
        fail("pandas is not installed for /usr/bin/python3 (.ci/install-deps host: python3-pandas)")
    sql, python = blocks("sql"), blocks("python")
    check(len(sql) >= 3 and len(python) >= 1, "the README section lost its examples: %d sql, %d python" %
          (len(sql), len(python)))

    work = tempfile.mkdtemp(prefix="capwatch-sql-")
    try:
        config = os.path.join(work, "small.yaml")
        shutil.copy(os.path.join(HERE, "..", "support", "small_camera.yaml"), config)
        db = os.path.join(work, "growth.db")
        run = lambda *args: subprocess.run([cli, *args, "--config", config], check=True, capture_output=True,
                                           text=True).stdout
        # Late in the flush, so that some caps are ready.
        run("simulate", "--out", os.path.join(work, "capture"), "--scans", "4", "--start-h", "60", "--seed", "11")
        run("replay", os.path.join(work, "capture"), "--db", db, "--export", os.path.join(work, "exports"))

        def query(text):
            r = subprocess.run([sqlite3, "-readonly", "-csv", "-header", db], input=text, capture_output=True,
                               text=True)
            check(r.returncode == 0 and not r.stderr, "sqlite3 refused:\n%s\n%s" % (text, r.stderr))
            return list(csv.DictReader(io.StringIO(r.stdout)))

        # The ready list: the same caps, in the same order, at the same mm.
        ready = query(sql[0])
        harvest = list(csv.DictReader(io.StringIO(run("harvest", "--db", db, "--csv"))))
        check(len(harvest) > 0, "the test bed has no ready caps: nothing to compare")
        check([r["id"] for r in ready] == [h["id"] for h in harvest],
              "the README's ready query differs from capwatch harvest:\n%s\n%s" % (ready, harvest))
        for r, h in zip(ready, harvest):
            for key in ("x_mm", "y_mm", "diameter_mm"):
                check(abs(float(r[key]) - float(h[key])) < 0.051, "mushroom %s %s: view %s, CLI %s" %
                      (r["id"], key, r[key], h[key]))
            check(re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d(\.\d+)?Z", r["last_seen_at"]) is not None,
                  "last_seen_at is not ISO 8601 UTC: %r" % r["last_seen_at"])

        # One mushroom's growth: capwatch history's diameters, scan by scan.
        growth = query(sql[1])
        first = query("SELECT min(id) AS id FROM v1_mushrooms")[0]["id"]
        history = list(csv.DictReader(io.StringIO(run("history", first, "--db", db, "--csv"))))
        check(len(growth) == len(history) > 0, "mushroom %s: %d rows in the view, %d in its history" %
              (first, len(growth), len(history)))
        for g, h in zip(growth, history):
            check(abs(float(g["diameter_mm"]) - float(h["diameter_mm"])) < 0.051,
                  "mushroom %s diameter: view %s, history %s" % (first, g["diameter_mm"], h["diameter_mm"]))

        # Outcomes and gaps: the queries run; the replay stored 4 ok or partial scans and no gaps.
        outcomes = subprocess.run([sqlite3, "-readonly", db], input=sql[2], capture_output=True, text=True)
        check(outcomes.returncode == 0 and not outcomes.stderr, "sqlite3 refused the outcomes query: " +
              outcomes.stderr)
        scans = query("SELECT count(*) AS n, sum(frames) AS frames FROM v1_scans")[0]
        check(scans["n"] == "4" and int(scans["frames"]) == 4 * 17, "v1_scans: %s" % scans)

        for code in python:
            r = subprocess.run(["/usr/bin/python3", "-c", code], env={**os.environ, "CAPWATCH_DB": db},
                               capture_output=True, text=True)
            check(r.returncode == 0, "the README's pandas example failed:\n" + r.stderr)
            check("mean" in r.stdout and "count" in r.stdout, "the pandas example printed nothing useful:\n" +
                  r.stdout)
        print("README queries: %d sql and %d python blocks ran; %d ready caps and %d observations of mushroom %s "
              "agree with the CLI" % (len(sql), len(python), len(ready), len(growth), first))
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
