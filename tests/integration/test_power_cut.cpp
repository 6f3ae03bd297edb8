// Power cuts: capwatchd killed at crash points and random moments, and then
// every write it had not fsynced is lost (tests/support/powercut.h says what
// this models and what it does not). After each cut the database opens whole
// and agrees with the exports and raw frames beside it, and the next start
// carries on.
#include "daemon_process.h"
#include "powercut.h"
#include "state_checks.h"
#include "temp_dir.h"

#include <catch2/catch.hpp>
#include <sqlite3.h>

#include <random>

using capwatch::testing::check_after_kill;
using capwatch::testing::Daemon;
using capwatch::testing::PowerCut;
using capwatch::testing::read_file;
using capwatch::testing::stored_ids;
using capwatch::testing::TempDir;
using capwatch::testing::write_config;
namespace fs = std::filesystem;

namespace {

// The first open after the cut, as the daemon's next start makes it: SQLite
// replays or discards the write-ahead log here.
std::string open_after_cut(const fs::path& db_file) {
    if (!fs::exists(db_file))
        return "ok";
    sqlite3* h = nullptr;
    REQUIRE(sqlite3_open_v2(db_file.c_str(), &h, SQLITE_OPEN_READWRITE, nullptr) == SQLITE_OK);
    sqlite3_stmt* st = nullptr;
    std::string result = "prepare failed";
    if (sqlite3_prepare_v2(h, "PRAGMA integrity_check", -1, &st, nullptr) == SQLITE_OK &&
        sqlite3_step(st) == SQLITE_ROW)
        result = reinterpret_cast<const char*>(sqlite3_column_text(st, 0));
    else
        result = sqlite3_errmsg(h);
    sqlite3_finalize(st);
    sqlite3_close(h);
    return result;
}

} // namespace

TEST_CASE("capwatchd through 30 power cuts that lose every unsynced write: the database opens whole and agrees with "
          "its exports and raw frames",
          "[cli][daemon][crash][powercut]") {
    TempDir dir("powercut");
    const std::string rig = capwatch::testing::fast_rig_yaml(1.0);
    // As in the crash test: raw frames kept but held to the newest folder,
    // so retention removes one every scan, and scans back to back.
    const fs::path cfg = write_config(dir.path(), "rig.yaml", rig + "schedule:\n  interval_min: 0.01\n", "state",
                                      "  raw_frames:\n    keep: true\n    max_mb: 0.001\n");
    const fs::path state = dir / "state";
    PowerCut power(state, dir / "durable");
    const auto env_with = [&](const std::string& crash_at) {
        auto env = power.env(CAPWATCH_POWERCUT_SHIM);
        if (!crash_at.empty())
            env.emplace_back("CAPWATCH_CRASH_AT", crash_at);
        return env;
    };

    // The moments where a lost write would do most harm: just after a
    // commit, just after an export or raw folder went into place, and
    // inside retention.
    std::vector<std::string> points;
    for (const char* name : {"db.committed", "export.done", "raw.done", "export.staged", "retention.remove"})
        for (const int n : {1, 2, 3})
            points.push_back(std::string(name) + ":" + std::to_string(n));
    for (const int n : {5, 17, 30})
        points.push_back("capture.frame:" + std::to_string(n));
    points.push_back("run.begin:1");
    points.push_back("db.before_commit:2");
    std::mt19937 rng(20261217);
    std::uniform_int_distribution<int> delay_ms(1500, 7000);
    for (int k = 0; k < 10; ++k)
        points.push_back("");
    REQUIRE(points.size() == 30);

    PowerCut::Loss total;
    int cuts_that_lost = 0;
    for (const std::string& point : points) {
        const std::set<std::string> before = stored_ids(state);
        power.settle();
        std::string what = point;
        int rc = 0;
        {
            Daemon d({"--config", cfg.string(), "--cycles", point.empty() ? "100" : "8"}, "", dir / "log.txt", false,
                     env_with(point));
            if (point.empty()) {
                const int ms = delay_ms(rng);
                what = "a random moment, " + std::to_string(ms) + " ms in";
                std::this_thread::sleep_for(std::chrono::milliseconds(ms));
                ::kill(d.pid, SIGKILL);
                rc = d.wait(std::chrono::seconds(30));
            } else {
                rc = d.wait(std::chrono::seconds(180));
            }
        }
        INFO("power cut at " << what << "\n" << read_file(dir / "log.txt"));
        REQUIRE(rc == 128 + SIGKILL);
        const PowerCut::Loss loss = power.cut(rng);
        total.rolled_back += loss.rolled_back;
        total.cut_short += loss.cut_short;
        total.bytes_lost += loss.bytes_lost;
        cuts_that_lost += loss.rolled_back + loss.cut_short > 0 ? 1 : 0;
        REQUIRE(open_after_cut(state / "growth.db") == "ok");
        check_after_kill(state, before, "power cut at " + what);
    }
    // The model really took writes away (else this proves nothing): most
    // cuts lose something (at least the database's shared-memory index,
    // which is never synced), though not the same files each time.
    INFO("files rolled back " << total.rolled_back << ", cut short " << total.cut_short << ", bytes lost "
                              << total.bytes_lost << "; cuts that lost something " << cuts_that_lost);
    CHECK(cuts_that_lost >= 15);
    CHECK(total.bytes_lost > 0);

    // A last run to its clean end finishes what the last cut left.
    const std::set<std::string> before = stored_ids(state);
    power.settle();
    {
        Daemon d({"--config", cfg.string(), "--cycles", "2"}, "", dir / "log.txt", false, env_with(""));
        INFO(read_file(dir / "log.txt"));
        REQUIRE(d.wait(std::chrono::seconds(120)) == 0);
    }
    check_after_kill(state, before, "the last, clean run");
    CHECK(stored_ids(state).size() >= 15);
}
