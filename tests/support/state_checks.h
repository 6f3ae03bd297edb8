#pragma once
// What must hold in capwatchd's state folder after it was killed (SIGKILL,
// or a power cut modelled by powercut.h): for the crash and power-cut tests.
#include "capwatch/daemon/common/time_text.h"
#include "capwatch/storage/capture_set.h"
#include "capwatch/storage/growth_db.h"
#include "capwatch/storage/scan_export.h"

#include <catch2/catch.hpp>
#include <sqlite3.h>

#include <filesystem>
#include <map>
#include <set>
#include <string>

namespace capwatch::testing {

// One integer from the database, read through its own connection.
inline long long query_int(const std::filesystem::path& db, const std::string& sql) {
    sqlite3* h = nullptr;
    REQUIRE(sqlite3_open_v2(db.c_str(), &h, SQLITE_OPEN_READONLY, nullptr) == SQLITE_OK);
    sqlite3_stmt* st = nullptr;
    REQUIRE(sqlite3_prepare_v2(h, sql.c_str(), -1, &st, nullptr) == SQLITE_OK);
    REQUIRE(sqlite3_step(st) == SQLITE_ROW);
    const long long v = sqlite3_column_int64(st, 0);
    sqlite3_finalize(st);
    sqlite3_close(h);
    return v;
}

namespace fs = std::filesystem;
namespace storage = capwatch::storage;

// Everything that must hold after a kill. `before_run` are the scans that
// runs before the killed one stored: the restart must have put their exports
// in place.
inline void check_after_kill(const fs::path& state, const std::set<std::string>& before_run, const std::string& what) {
    INFO(what);
    const fs::path db_file = state / "growth.db";
    if (!fs::exists(db_file))
        return; // killed before the database was made
    const auto db = storage::GrowthDb::open(db_file, true);
    REQUIRE(db.integrity() == "ok");
    // Scan ids and start times never go backwards.
    const auto scans = db.scans();
    for (size_t i = 1; i < scans.size(); ++i) {
        INFO(scans[i - 1].scan_id << " " << scans[i - 1].started_at << " then " << scans[i].scan_id << " "
                                  << scans[i].started_at);
        CHECK(scans[i].scan_id > scans[i - 1].scan_id);
        CHECK(capwatch::app::parse_utc(scans[i].started_at) >= capwatch::app::parse_utc(scans[i - 1].started_at));
    }
    // All or nothing in the database: each scan row has exactly the
    // observations it counts, and a stored scan has all its frames.
    CHECK(query_int(db_file, "SELECT count(*) FROM scans s WHERE s.caps != "
                             "(SELECT count(*) FROM observations o WHERE o.scan = s.seq)") == 0);
    std::map<std::string, storage::ScanRow> stored;
    for (const auto& s : scans) {
        if (s.status == "failed")
            continue;
        CHECK(s.frames == 17);
        CHECK(s.mushrooms > 0);
        stored[s.scan_id] = s;
    }
    // All or nothing in the exports: a folder in place is whole and agrees
    // with its row; the runs before this one left nothing unfinished.
    const fs::path exports = state / "exports";
    std::set<std::string> in_place;
    if (fs::is_directory(exports))
        for (const auto& e : fs::directory_iterator(exports)) {
            const std::string name = e.path().filename().string();
            if (name[0] == '.')
                continue; // this run's unfinished work, for the next start
            INFO("export " << name);
            REQUIRE(stored.count(name) == 1);
            const storage::ScanExport ex = storage::read_scan_export(e.path(), false);
            CHECK(ex.scan_id == name);
            CHECK(static_cast<int>(ex.mushrooms.size()) == stored[name].mushrooms);
            in_place.insert(name);
        }
    for (const auto& id : before_run) {
        INFO("scan " << id << " was stored before the last start");
        CHECK(in_place.count(id) == 1);
    }
    // Raw frames: what is in place reads back whole.
    if (fs::exists(state / "raw" / "capture.yaml")) {
        const auto raw = storage::CaptureSet::open(state / "raw");
        for (const auto& id : raw.scan_ids()) {
            INFO("raw scan " << id);
            CHECK(stored.count(id) == 1);
            const auto scan = raw.read_scan(id);
            CHECK(scan.frames.size() == 17);
            CHECK_FALSE(raw.load_frame(scan, 16).depth.empty());
        }
    }
}

inline std::set<std::string> stored_ids(const fs::path& state) {
    std::set<std::string> out;
    if (!fs::exists(state / "growth.db"))
        return out;
    for (const auto& s : storage::GrowthDb::open(state / "growth.db", true).scans())
        if (s.status != "failed")
            out.insert(s.scan_id);
    return out;
}

} // namespace capwatch::testing
