// The clock of a Jetson without an RTC battery: unsynchronised at boot
// until NTP answers, and jumping. capwatchd reads the wall clock through
// CAPWATCH_CLOCK_OFFSET_FILE here (time_text.cpp), which stands where the
// real jump would.
#include "capwatch/daemon/common/time_text.h"
#include "capwatch/storage/growth_db.h"

#include "daemon_process.h"
#include "temp_dir.h"

#include <catch2/catch.hpp>
#include <sqlite3.h>

using capwatch::testing::Daemon;
using capwatch::testing::NotifySocket;
using capwatch::testing::read_file;
using capwatch::testing::TempDir;
using capwatch::testing::write_config;
using Catch::Matchers::Contains;
namespace fs = std::filesystem;

namespace {

std::vector<int> clock_synced_column(const fs::path& db) {
    sqlite3* h = nullptr;
    REQUIRE(sqlite3_open_v2(db.c_str(), &h, SQLITE_OPEN_READONLY, nullptr) == SQLITE_OK);
    sqlite3_stmt* st = nullptr;
    REQUIRE(sqlite3_prepare_v2(h, "SELECT coalesce(clock_synced, -1) FROM scans ORDER BY seq", -1, &st, nullptr) ==
            SQLITE_OK);
    std::vector<int> out;
    while (sqlite3_step(st) == SQLITE_ROW)
        out.push_back(sqlite3_column_int(st, 0));
    sqlite3_finalize(st);
    sqlite3_close(h);
    return out;
}

} // namespace

TEST_CASE("capwatchd: scans before the clock is synchronised are marked, and a backward jump never makes a stored "
          "time run backwards",
          "[cli][daemon][clock]") {
    TempDir dir("clock");
    const std::string rig = capwatch::testing::fast_rig_yaml(1.0);
    fs::create_directories(dir / "timesync");
    const fs::path synced = dir / "timesync" / "synchronized";
    const fs::path cfg = write_config(dir.path(), "rig.yaml",
                                      rig + "schedule:\n  interval_min: 0.01\n  clock_sync: timesyncd\n"
                                            "  clock_synced_file: '" + synced.string() + "'\n");
    const fs::path offset = dir / "offset";
    std::ofstream(offset) << "0\n";
    NotifySocket sock(dir / "notify.sock");
    Daemon d({"--config", cfg.string(), "--cycles", "16"}, sock.path(), dir / "log.txt", false,
             {{"CAPWATCH_CLOCK_OFFSET_FILE", offset.string()}});
    // The daemon's log comes with a wait that fails.
    const auto reach = [&](const std::string& scan) {
        const bool reached = sock.wait_for("last scan " + scan, std::chrono::seconds(120));
        INFO("waiting for scan " << scan << "\n" << read_file(dir / "log.txt"));
        REQUIRE(reached);
    };
    reach("000003");
    std::ofstream(synced) << ""; // timesyncd has synchronised
    reach("000006");
    std::ofstream(offset) << "-3600\n"; // the clock jumps back an hour
    reach("000010");
    std::ofstream(offset) << "0\n"; // and is put right
    const int rc = d.wait(std::chrono::seconds(120));
    const std::string log = read_file(dir / "log.txt");
    INFO(log);
    REQUIRE(rc == 0);
    CHECK_THAT(log, Contains("the clock is not synchronised") && Contains("the clock is synchronised: scans from"));
    CHECK_THAT(log, Contains("s behind the last stored scan") && Contains("the clock has caught up"));
    CHECK_THAT(log, Contains("the wall clock jumped by -3600 s"));

    const auto db = capwatch::storage::GrowthDb::open(dir / "state" / "growth.db", true);
    const auto scans = db.scans();
    REQUIRE(scans.size() == 16);
    for (size_t i = 1; i < scans.size(); ++i) {
        INFO(scans[i - 1].started_at << " then " << scans[i].started_at);
        CHECK(capwatch::app::parse_utc(scans[i].started_at) >= capwatch::app::parse_utc(scans[i - 1].started_at));
        CHECK(capwatch::app::parse_utc(scans[i].finished_at) >= capwatch::app::parse_utc(scans[i].started_at));
    }
    // The last scans carry the clock's own time again.
    CHECK(*capwatch::app::parse_utc(scans.back().started_at) > capwatch::app::wall_clock_s() - 120);
    // Unsynchronised first, synchronised after, never the other way.
    const std::vector<int> marks = clock_synced_column(dir / "state" / "growth.db");
    REQUIRE(marks.size() == 16);
    CHECK(marks.front() == 0);
    CHECK(marks.back() == 1);
    CHECK(std::is_sorted(marks.begin(), marks.end()));
    CHECK(std::count(marks.begin(), marks.end(), 0) >= 3);
}
