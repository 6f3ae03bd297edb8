// Crash consistency: capwatchd killed with SIGKILL at every named crash
// point (capwatch/storage/crash_point.h) across capture, processing, store,
// export, raw frames and retention, and at random moments, then started
// again. After every kill the database and the files beside it must be
// whole, and every restart must record the time the daemon was down.
#include "capwatch/daemon/common/time_text.h"
#include "capwatch/storage/capture_set.h"
#include "capwatch/storage/growth_db.h"
#include "capwatch/storage/scan_export.h"

#include "daemon_process.h"
#include "state_checks.h"
#include "temp_dir.h"

#include <catch2/catch.hpp>
#include <sqlite3.h>

#include <map>
#include <random>
#include <set>

using capwatch::testing::check_after_kill;
using capwatch::testing::Daemon;
using capwatch::testing::query_int;
using capwatch::testing::read_file;
using capwatch::testing::stored_ids;
using capwatch::testing::TempDir;
using capwatch::testing::write_config;
using Catch::Matchers::StartsWith;
namespace fs = std::filesystem;
namespace storage = capwatch::storage;

namespace {

double wall_now() { return capwatch::app::wall_clock_s(); }

struct Run {
    double started_s = 0, ended_s = 0; // wall clock, as the test saw them
    bool recorded = true;              // false: killed before its start was committed
};

} // namespace

TEST_CASE("capwatchd killed at 51 crash points and 10 random moments: after each restart the database and files are "
          "whole, and the downtime is a gap",
          "[cli][daemon][crash]") {
    TempDir dir("crash");
    // The bed clock is the wall clock here, so gaps and scans share one.
    const std::string rig = capwatch::testing::fast_rig_yaml(1.0);
    // Raw frames kept and held to their newest folder, so retention removes
    // one every scan; exports kept whole, so each can be checked. Slots of
    // 0.6 s: the scans run back to back.
    const fs::path cfg = write_config(dir.path(), "rig.yaml", rig + "schedule:\n  interval_min: 0.01\n", "state",
                                      "  raw_frames:\n    keep: true\n    max_mb: 0.001\n");
    const fs::path state = dir / "state";

    struct Point {
        std::string name;
        int nth;
    };
    std::vector<Point> points;
    // Each within the 8 scans a run may take; spread over the first scans.
    for (const int n : {1, 3, 5, 7, 9, 11, 13, 15, 17, 18, 26, 34})
        points.push_back({"capture.frame", n});
    for (const char* name : {"process.start", "export.staged", "db.before_commit", "db.committed", "export.done",
                             "raw.done"})
        for (const int n : {1, 2, 3, 4})
            points.push_back({name, n});
    for (const int n : {1, 5, 10, 17, 20, 25, 34, 40})
        points.push_back({"raw.frame", n});
    for (const int n : {1, 2, 3, 4, 5, 6})
        points.push_back({"retention.remove", n});
    points.push_back({"run.begin", 1});
    REQUIRE(points.size() == 51);

    std::vector<Run> runs;
    for (size_t i = 0; i < points.size(); ++i) {
        const Point& p = points[i];
        const std::string what = p.name + ":" + std::to_string(p.nth);
        const std::set<std::string> before = stored_ids(state);
        const fs::path log = dir / "log.txt";
        Run run;
        run.started_s = wall_now();
        Daemon d({"--config", cfg.string(), "--cycles", "8"}, "", log, false, {{"CAPWATCH_CRASH_AT", what}});
        const int rc = d.wait(std::chrono::seconds(180));
        run.ended_s = wall_now();
        run.recorded = p.name != "run.begin";
        runs.push_back(run);
        INFO("crash point " << what << "\n" << read_file(log));
        REQUIRE(rc == 128 + SIGKILL); // the point was reached
        check_after_kill(state, before, what);
    }
    std::mt19937 rng(20261217);
    std::uniform_int_distribution<int> delay_ms(1500, 7000);
    for (int k = 0; k < 10; ++k) {
        const int ms = delay_ms(rng);
        const std::set<std::string> before = stored_ids(state);
        const long long runs_before = query_int(state / "growth.db", "SELECT count(*) FROM runs");
        Run run;
        run.started_s = wall_now();
        // More scans than the delay allows: the kill lands mid-run, not in a clean stop.
        Daemon d({"--config", cfg.string(), "--cycles", "100"}, "", dir / "log.txt", false);
        std::this_thread::sleep_for(std::chrono::milliseconds(ms));
        ::kill(d.pid, SIGKILL);
        const int rc = d.wait(std::chrono::seconds(30));
        run.ended_s = wall_now();
        // On a busy machine even 1.5 s may end a start before its run row
        // is committed: the database says whether it was.
        run.recorded = query_int(state / "growth.db", "SELECT count(*) FROM runs") > runs_before;
        runs.push_back(run);
        INFO("killed after " << ms << " ms\n" << read_file(dir / "log.txt"));
        REQUIRE(rc == 128 + SIGKILL);
        check_after_kill(state, before, "random kill after " + std::to_string(ms) + " ms");
    }
    // A last run to its end: it finishes what the last kill left, and stops cleanly.
    const std::set<std::string> before = stored_ids(state);
    Run last;
    last.started_s = wall_now();
    Daemon d({"--config", cfg.string(), "--cycles", "2"}, "", dir / "log.txt", false);
    const int rc = d.wait(std::chrono::seconds(120));
    last.ended_s = wall_now();
    runs.push_back(last);
    INFO(read_file(dir / "log.txt"));
    REQUIRE(rc == 0);
    check_after_kill(state, before, "the last, clean run");
    for (const auto& e : fs::directory_iterator(state / "exports"))
        CHECK(e.path().filename().string()[0] != '.'); // nothing unfinished is left
    for (const auto& e : fs::directory_iterator(state / "raw" / "scans"))
        CHECK(e.path().filename().string()[0] != '.');

    // Each start after the first recorded the downtime before it, from the
    // killed run's last sign of life to the start.
    std::vector<Run> recorded;
    for (const Run& r : runs)
        if (r.recorded)
            recorded.push_back(r);
    const auto db = storage::GrowthDb::open(state / "growth.db", true);
    std::vector<storage::GapRow> downtime;
    for (const auto& g : db.gaps())
        if (g.reason.rfind("daemon not running", 0) == 0)
            downtime.push_back(g);
    REQUIRE(query_int(state / "growth.db", "SELECT count(*) FROM runs") == static_cast<long long>(recorded.size()));
    REQUIRE(downtime.size() == recorded.size() - 1);
    for (size_t k = 0; k < downtime.size(); ++k) {
        const storage::GapRow& g = downtime[k];
        INFO("downtime " << k << ": " << g.slot_at << " to " << g.ended_at << ", " << g.reason);
        CHECK_THAT(g.reason, StartsWith("daemon not running (no clean stop"));
        CHECK_FALSE(g.ended_at.empty());
        // It starts inside the killed run and ends at the next start.
        CHECK(g.slot_s >= recorded[k].started_s - 1.0);
        CHECK(g.slot_s <= recorded[k].ended_s + 0.01);
        CHECK(g.ended_s >= recorded[k + 1].started_s - 0.01);
        CHECK(g.ended_s <= recorded[k + 1].ended_s);
        CHECK(g.ended_s >= g.slot_s);
    }
    // Scans went on across the kills.
    CHECK(db.scans().size() >= 20);
}
