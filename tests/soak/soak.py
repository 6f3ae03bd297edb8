#!/usr/bin/env python3
"""make soak: a simulated week of capwatchd (1008 scans, sped up) with a mix
of faults, each switched in by rewriting the config and sending SIGHUP, as a
person would:

  camera stalls past the grab timeout, GRBL line noise, a rail alarm, the
  database held by another process, a disk under storage.min_free_mb, the
  clock jumping back, a config that fails to reload, plain SIGHUP reloads.

It reports the scans ok, partial and failed, the gaps by reason, peak RSS,
RSS and descriptor drift, and anything lost (a captured scan without its row:
must be none). Not part of CI: its figures go in the README.

Usage: tests/soak/soak.py BUILD_DIR [--cycles N] [--work DIR] [--phase-scans K]
"""
import argparse
import json
import os
import shutil
import signal
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
SMALL_CAMERA = os.path.join(HERE, "..", "support", "small_camera.yaml")

# Each phase: a name and the config lines it adds (None: the action is not
# a config change). Cycled through every `phase_scans` stored scans.
PHASES = [
    ("plain SIGHUP reload", ""),
    ("camera stall past the grab timeout", "simulator:\n  stall_grab: 4\n  stall_s: 1.5\n"),
    ("GRBL line noise", "rail:\n  sim_garbage_every_n_lines: 5\n"),
    ("rail alarm", "rail:\n  sim_alarm_on_move: 6\n"),
    ("database held by another process", None),
    ("disk under storage.min_free_mb", "storage-floor"),
    ("clock jumps back 10 min", None),
    ("a config that fails to reload", "broken"),
]


def config_text(state, extra, floor_mb):
    with open(SMALL_CAMERA) as f:
        base = f.read()
    # One map per section: merge the phase's lines into the base sections.
    sections = {
        "rail": ["  sim_speedup: 200.0", "  settle_s: 0.0"],
        "light": ["  warmup_s: 0.0"],
        "simulator": ["  bed_time_scale: 1.0", "  start_h: 36.0"],
        "schedule": ["  interval_min: 0.02", "  clock_sync: 'off'"],
        "storage": [f"  state_dir: '{state}'", f"  min_free_mb: {floor_mb}",
                    "  raw_frames:", "    keep: true", "    max_mb: 20", "  exports:", "    max_mb: 20"],
        "api": ["  port: 0"],
    }
    if extra and extra not in ("storage-floor", "broken"):
        current = None
        for line in extra.splitlines():
            if not line.startswith(" "):
                current = line.rstrip(":")
                sections.setdefault(current, [])
            else:
                sections[current].append(line)
    camera_extra = "  grab_timeout_s: 1.0\n"
    text = base.replace("camera:\n", "camera:\n" + camera_extra, 1)
    for name, lines in sections.items():
        text += name + ":\n" + "\n".join(lines) + "\n"
    if extra == "broken":
        text = text.replace("interval_min: 0.02", "interval_min: fast")  # refused: the old config stays
    return text


def free_mb(path):
    st = os.statvfs(path)
    return st.f_bavail * st.f_frsize / 1e6


class Sampler(threading.Thread):
    """RSS, peak RSS and open descriptors of the daemon, once a second."""

    def __init__(self, pid, db):
        super().__init__(daemon=True)
        self.pid, self.db = pid, db
        self.samples = []  # (t, scans stored, rss_kb, fds)
        self.peak_kb = 0
        self.stop = False

    def run(self):
        t0 = time.time()
        while not self.stop:
            try:
                with open(f"/proc/{self.pid}/status") as f:
                    status = dict(line.split(":", 1) for line in f if ":" in line)
                rss = int(status["VmRSS"].split()[0])
                self.peak_kb = max(self.peak_kb, int(status["VmHWM"].split()[0]))
                fds = len(os.listdir(f"/proc/{self.pid}/fd"))
                self.samples.append((time.time() - t0, stored_scans(self.db), rss, fds))
            except (OSError, KeyError, ValueError):
                pass
            time.sleep(1.0)


def stored_scans(db):
    if not os.path.exists(db):
        return 0
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1) as c:
            return c.execute("SELECT count(*) FROM scans").fetchone()[0]
    except sqlite3.Error:
        return -1


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("build")
    ap.add_argument("--cycles", type=int, default=1008)
    ap.add_argument("--work", default=None)
    ap.add_argument("--phase-scans", type=int, default=24)
    args = ap.parse_args()
    work = args.work or tempfile.mkdtemp(prefix="capwatch-soak-")
    shutil.rmtree(work, ignore_errors=True)
    os.makedirs(work)
    state = os.path.join(work, "state")
    db = os.path.join(state, "growth.db")
    cfg = os.path.join(work, "rig.yaml")
    offset = os.path.join(work, "clock-offset")
    with open(offset, "w") as f:
        f.write("0\n")
    base_floor = 1.0
    with open(cfg, "w") as f:
        f.write(config_text(state, "", base_floor))
    env = dict(os.environ, CAPWATCH_CLOCK_OFFSET_FILE=offset)
    log = open(os.path.join(work, "capwatchd.log"), "w")
    t_start = time.time()
    proc = subprocess.Popen([os.path.join(args.build, "capwatchd"), "--config", cfg, "--cycles", str(args.cycles)],
                            stdout=log, stderr=subprocess.STDOUT, env=env)
    sampler = Sampler(proc.pid, db)
    sampler.start()
    injected = {name: 0 for name, _ in PHASES}
    reloads = 0
    phase = 0
    next_switch = args.phase_scans
    while proc.poll() is None:
        time.sleep(0.2)
        n = stored_scans(db)
        if n < next_switch:
            continue
        next_switch += args.phase_scans
        phase = (phase + 1) % len(PHASES)
        name, extra = PHASES[phase]
        injected[name] += 1
        # Each phase starts from the plain config and a true clock, plus its own fault.
        with open(offset, "w") as f:
            f.write("-600\n" if name.startswith("clock") else "0\n")
        floor = round(free_mb(work) + 50.0, 1) if extra == "storage-floor" else base_floor
        with open(cfg, "w") as f:
            f.write(config_text(state, extra or "", floor))
        proc.send_signal(signal.SIGHUP)
        reloads += 1
        if name.startswith("database"):
            with sqlite3.connect(db, timeout=30) as c:
                c.execute("BEGIN EXCLUSIVE")
                time.sleep(8.0)
                c.rollback()
    proc.wait()
    sampler.stop = True
    sampler.join()
    log.close()
    wall_s = time.time() - t_start

    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as c:
        rows = c.execute("SELECT scan_id, status, started_at FROM scans ORDER BY seq").fetchall()
        gaps = c.execute("SELECT reason FROM gaps").fetchall()
        integrity = c.execute("PRAGMA integrity_check").fetchone()[0]
    ids = [int(r[0]) for r in rows]
    lost = args.cycles - len(rows)
    contiguous = ids == list(range(1, len(ids) + 1))
    backwards = sum(1 for a, b in zip(rows, rows[1:]) if b[2] < a[2])
    by_status = {s: sum(1 for r in rows if r[1] == s) for s in ("ok", "partial", "failed")}
    gap_reasons = {}
    for (reason,) in gaps:
        key = "a scan overran its slot" if reason.endswith("was still running") else reason.split(" (")[0]
        gap_reasons[key] = gap_reasons.get(key, 0) + 1
    s = sampler.samples
    tenth = max(1, len(s) // 10)
    early_rss = statistics.median(x[2] for x in s[tenth:2 * tenth]) if len(s) > 2 * tenth else 0
    late_rss = statistics.median(x[2] for x in s[-tenth:]) if s else 0
    early_fds = statistics.median(x[3] for x in s[tenth:2 * tenth]) if len(s) > 2 * tenth else 0
    late_fds = statistics.median(x[3] for x in s[-tenth:]) if s else 0
    report = {
        "cycles": args.cycles, "exit_code": proc.returncode, "wall_s": round(wall_s),
        "scans": by_status, "rows": len(rows), "lost": lost, "ids_contiguous": contiguous,
        "times_backwards": backwards, "integrity": integrity, "gaps": gap_reasons,
        "faults_injected": injected, "sighup_reloads": reloads,
        "peak_rss_mb": round(sampler.peak_kb / 1024, 1),
        "rss_drift_mb": round((late_rss - early_rss) / 1024, 1),
        "fd_drift": late_fds - early_fds, "fds_late": late_fds,
        "work": work,
    }
    with open(os.path.join(work, "soak.json"), "w") as f:
        json.dump(report, f, indent=2)
    print(json.dumps(report, indent=2))
    ok = proc.returncode == 0 and lost == 0 and contiguous and backwards == 0 and integrity == "ok"
    print("soak:", "passed" if ok else "FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
