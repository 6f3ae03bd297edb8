#include "capwatch/storage/capture_set.h"
#include "capwatch/storage/growth_db.h"

#include "temp_dir.h"

#include <catch2/catch.hpp>
#include <sqlite3.h>

#include <fstream>

using namespace capwatch::storage;
using capwatch::testing::TempDir;
using Catch::Matchers::Contains;
namespace fs = std::filesystem;

namespace {

ScanRecord scan_record(int k) {
    ScanRecord s;
    s.scan_id = scan_id_of(k);
    s.started_at = "2025-03-18T08:" + std::string(k < 10 ? "0" : "") + std::to_string(k) + ":00Z";
    s.finished_at = s.started_at;
    s.started_s = 1742284800.0 + 600.0 * k;
    s.frames = 17;
    s.timing_json = "{\"total\": 200}";
    s.pipeline_version = "test";
    s.config_hash = "abc";
    s.export_dir = "/tmp/x";
    return s;
}

std::vector<ObservationRecord> observations(int k, int count) {
    std::vector<ObservationRecord> out;
    for (int id = 1; id <= count; ++id) {
        ObservationRecord o;
        o.mushroom_id = id;
        o.x_mm = 10.0 * id;
        o.y_mm = -5.25;
        o.diameter_mm = 20.0 + k + 0.1 * id;
        o.feret_mm = o.diameter_mm + 1;
        o.height_mm = 15.3;
        o.area_mm2 = 314.0;
        o.flatness = 0.7;
        o.outline = std::vector<uint8_t>(16, 40);
        out.push_back(o);
    }
    return out;
}

// Runs one statement on the file outside capwatch, as another tool would.
void raw_exec(const fs::path& file, const std::string& sql) {
    sqlite3* db = nullptr;
    REQUIRE(sqlite3_open(file.string().c_str(), &db) == SQLITE_OK);
    REQUIRE(sqlite3_exec(db, sql.c_str(), nullptr, nullptr, nullptr) == SQLITE_OK);
    sqlite3_close(db);
}

} // namespace

// Another process's connection (a sqlite3 shell, a backup) holding the
// database's write lock until it goes.
class HeldLock {
public:
    explicit HeldLock(const fs::path& file) {
        REQUIRE(sqlite3_open(file.string().c_str(), &m_db) == SQLITE_OK);
        REQUIRE(sqlite3_exec(m_db, "BEGIN EXCLUSIVE", nullptr, nullptr, nullptr) == SQLITE_OK);
    }
    ~HeldLock() {
        sqlite3_exec(m_db, "ROLLBACK", nullptr, nullptr, nullptr);
        sqlite3_close(m_db);
    }
    HeldLock(const HeldLock&) = delete;
    HeldLock& operator=(const HeldLock&) = delete;

private:
    sqlite3* m_db = nullptr;
};

TEST_CASE("growth db: a database locked by another process is named as such, and nothing stored is lost", "[db][bad-input]") {
    TempDir dir("db");
    const fs::path file = dir / "growth.db";
    {
        GrowthDb db = GrowthDb::open(file);
        db.store_scan(scan_record(1), observations(1, 3), {}, {});
    }
    GrowthDb db = GrowthDb::open(file);
    {
        const HeldLock lock(file);
        // After the 5 s busy timeout: the file and the likely cause.
        CHECK_THROWS_AS(db.store_scan(scan_record(2), observations(2, 3), {}, {}), DbLocked);
        CHECK_THROWS_WITH(db.record_gap("2025-03-18T08:20:00Z", 1.0, "test"),
                          Contains(file.string()) && Contains("locked by another process"));
        // Readers go on under WAL while the lock is held.
        CHECK(GrowthDb::open(file, true).scans().size() == 1);
    }
    // Once it goes, writes go through, and the earlier scan is intact.
    db.store_scan(scan_record(2), observations(2, 3), {}, {});
    const auto scans = db.scans();
    REQUIRE(scans.size() == 2);
    CHECK(scans[0].scan_id == "000001");
    CHECK(db.history(1).size() == 2);

    // A new database that another process holds before capwatch made it.
    const fs::path fresh = dir / "fresh.db";
    raw_exec(fresh, "CREATE TABLE other (x)");
    const HeldLock lock(fresh);
    CHECK_THROWS_WITH(GrowthDb::open(fresh), Contains("fresh.db") && Contains("locked by another process"));
}

TEST_CASE("growth db: self-tests round-trip, newest last", "[db]") {
    TempDir dir("db");
    GrowthDb db = GrowthDb::open(dir / "growth.db");
    CHECK(db.self_tests().empty());
    db.record_self_test({"2025-03-18T08:00:00Z", false, {"disk (900 MB free)", "database"}, {"rail: no banner"}, "0.1.0"});
    db.record_self_test({"2025-03-18T08:01:00Z", true, {"disk (900 MB free)", "rail", "camera"}, {}, "0.1.0"});
    const auto all = db.self_tests();
    REQUIRE(all.size() == 2);
    CHECK_FALSE(all[0].ok);
    CHECK(all[0].passed == std::vector<std::string>{"disk (900 MB free)", "database"});
    CHECK(all[0].failed == std::vector<std::string>{"rail: no banner"});
    CHECK(all[1].ok);
    CHECK(all[1].failed.empty());
    const auto last = db.self_tests(1);
    REQUIRE(last.size() == 1);
    CHECK(last[0].at == "2025-03-18T08:01:00Z");
}

TEST_CASE("growth db: scans, observations and histories round-trip", "[db]") {
    TempDir dir("db");
    const fs::path file = dir / "growth.db";
    {
        GrowthDb db = GrowthDb::open(file);
        CHECK(db.schema_version() == kGrowthDbVersion);
        for (int k = 1; k <= 3; ++k)
            db.store_scan(scan_record(k), observations(k, k == 2 ? 2 : 3), {{1, k == 1 ? "appeared" : "refound"}},
                          {{3, k == 3 ? "ready" : "growing"}});
        CHECK(db.has_scan("000002"));
        CHECK_FALSE(db.has_scan("000009"));
    }
    const GrowthDb db = GrowthDb::open(file, true);
    const auto h = db.history(3);
    REQUIRE(h.size() == 2); // mushroom 3 missed scan 2
    CHECK(h[0].scan_id == "000001");
    CHECK(h[1].diameter_mm == Approx(23.3));
    CHECK(h[1].y_mm == Approx(-5.3)); // kept at 0.1 mm
    CHECK(h[1].flatness == Approx(0.7));
    const auto all = db.mushrooms();
    REQUIRE(all.size() == 3);
    CHECK(all[2].state == "ready");
    CHECK(all[2].observations == 2);
    CHECK(all[2].first_seen == scan_record(1).started_at);
    CHECK(all[2].last_seen == scan_record(3).started_at);
    CHECK(db.mushrooms(std::string("ready")).size() == 1);
    const auto scans = db.scans(2);
    REQUIRE(scans.size() == 2);
    CHECK(scans[0].scan_id == "000002");
    CHECK(scans[0].mushrooms == 2);
    CHECK(db.max_mushroom_id() == 3);
    CHECK(db.observation_count() == 8);
    CHECK_THROWS_AS(db.history(42), NotFound);
    CHECK_THROWS_WITH(db.history(42), Contains("no mushroom 42"));
}

TEST_CASE("growth db: recent_history is the tail of the history within the window", "[db]") {
    TempDir dir("db");
    GrowthDb db = GrowthDb::open(dir / "growth.db");
    // 40 scans 10 minutes apart; mushroom 2 is missed in scans 35 and 36.
    for (int k = 1; k <= 40; ++k) {
        std::vector<ObservationRecord> obs = observations(k, 3);
        if (k == 35 || k == 36)
            obs.erase(obs.begin() + 1);
        db.store_scan(scan_record(k), obs, {}, {});
    }
    const auto full = db.history(2);
    REQUIRE(full.size() == 38);
    for (const double window_s : {0.0, 599.0, 600.0, 3 * 3600.0, 1e9}) {
        INFO("window " << window_s);
        const auto recent = db.recent_history(2, window_s);
        size_t expected = 0;
        for (const auto& o : full)
            expected += o.started_s >= full.back().started_s - window_s;
        REQUIRE(recent.size() == expected);
        for (size_t i = 0; i < recent.size(); ++i) {
            const auto& o = full[full.size() - recent.size() + i];
            CHECK(recent[i].scan_id == o.scan_id);
            CHECK(recent[i].diameter_mm == o.diameter_mm);
            CHECK(recent[i].outline_radius_mm == o.outline_radius_mm);
        }
    }
    CHECK(db.recent_history(2, 3 * 3600.0).size() == 17); // 3 h of 10-minute scans, less the two missed
    CHECK(db.recent_history(42, 3600.0).empty());
}

TEST_CASE("growth db: a scan is stored whole or not at all", "[db][bad-input]") {
    TempDir dir("db");
    GrowthDb db = GrowthDb::open(dir / "growth.db");
    db.store_scan(scan_record(1), observations(1, 3), {}, {});
    // The same scan again violates the unique scan id: nothing of it stays.
    CHECK_THROWS_AS(db.store_scan(scan_record(1), observations(2, 5), {}, {}), DbError);
    CHECK(db.observation_count() == 3);
    CHECK(db.max_mushroom_id() == 3);
    // A bad event kind fails the CHECK constraint after the observations went in: rolled back.
    CHECK_THROWS_AS(db.store_scan(scan_record(2), observations(2, 4), {{1, "eaten"}}, {}), DbError);
    CHECK_FALSE(db.has_scan("000002"));
    CHECK(db.observation_count() == 3);

    // A full disk (the file capped at its current size) mid-scan.
    db.set_max_pages(8);
    std::vector<ObservationRecord> many = observations(3, 400);
    CHECK_THROWS_WITH(db.store_scan(scan_record(3), many, {}, {}), Contains("full"));
    db.set_max_pages(1000000);
    CHECK(db.observation_count() == 3);
    CHECK_FALSE(db.has_scan("000003"));
    CHECK(db.integrity() == "ok");
    db.store_scan(scan_record(3), many, {}, {}); // and it works once there is room
    CHECK(db.observation_count() == 403);
}

TEST_CASE("growth db: refuses what it cannot safely use, naming the file", "[db][bad-input]") {
    TempDir dir("db");
    const fs::path text = dir / "notes.db";
    std::ofstream(text) << "this is not a database, just a grower's notes\n";
    CHECK_THROWS_WITH(GrowthDb::open(text), Contains(text.string()) && Contains("not a capwatch growth database"));

    const fs::path newer = dir / "newer.db";
    { GrowthDb::open(newer); }
    raw_exec(newer, "PRAGMA user_version = 99");
    CHECK_THROWS_WITH(GrowthDb::open(newer), Contains("schema version 99") && Contains("newer"));

    CHECK_THROWS_WITH(GrowthDb::open(dir / "missing.db", true), Contains("no such database"));

    const fs::path file = dir / "growth.db";
    { GrowthDb::open(file).store_scan(scan_record(1), observations(1, 2), {}, {}); }
    GrowthDb reader = GrowthDb::open(file, true);
    CHECK_THROWS_WITH(reader.store_scan(scan_record(2), observations(2, 2), {}, {}), Contains("readonly"));
    CHECK(reader.observation_count() == 2);
}

TEST_CASE("growth db: an empty SQLite file is migrated to the current schema", "[db]") {
    TempDir dir("db");
    const fs::path file = dir / "old.db";
    raw_exec(file, "PRAGMA user_version = 0"); // version 0: a SQLite file with no capwatch schema
    GrowthDb db = GrowthDb::open(file);
    CHECK(db.schema_version() == kGrowthDbVersion);
    db.store_scan(scan_record(1), observations(1, 1), {}, {});
    CHECK(db.integrity() == "ok");
    // Opening again leaves it as it is.
    GrowthDb again = GrowthDb::open(file);
    CHECK(again.observation_count() == 1);
}

TEST_CASE("growth db: every older schema version migrates to the newest, data kept", "[db]") {
    const auto steps = capwatch::storage::detail::migration_steps();
    REQUIRE(steps.size() == static_cast<size_t>(kGrowthDbVersion));
    for (int from = 0; from < kGrowthDbVersion; ++from) {
        INFO("from version " << from);
        TempDir dir("db");
        const fs::path file = dir / "old.db";
        // The database as a capwatch of version `from` left it.
        for (int v = 0; v < from; ++v)
            raw_exec(file, steps[static_cast<size_t>(v)]);
        raw_exec(file, "PRAGMA user_version = " + std::to_string(from));
        if (from >= 1) // two scans in the version 1 shape, with 3 and 2 caps
            raw_exec(file, R"sql(
                INSERT INTO scans (seq, scan_id, started_at, finished_at, started_s, status, reason, frames,
                                   timing_json, pipeline_version, config_hash, export_dir)
                VALUES (1, '000001', '2025-03-18T08:00:00Z', '2025-03-18T08:02:00Z', 1742284800,
                        'ok', '', 17, '{}', 'v1', 'h', '/x'),
                       (2, '000002', '2025-03-18T08:10:00Z', '2025-03-18T08:12:00Z', 1742285400,
                        'ok', '', 17, '{}', 'v1', 'h', '/x');
                INSERT INTO mushrooms VALUES (1, 1, 2, 'growing'), (2, 1, 2, 'growing'), (3, 1, 1, 'lost');
                INSERT INTO observations VALUES (1, 1, 100, 200, 250, 260, 180, 490, 720, NULL),
                                                (2, 1, 400, 200, 300, 310, 200, 700, 660, NULL),
                                                (3, 1, 700, 200, 150, 160, 100, 180, 660, NULL),
                                                (1, 2, 100, 200, 262, 270, 185, 540, 706, NULL),
                                                (2, 2, 400, 200, 311, 320, 204, 760, 656, NULL);
            )sql");
        if (from >= 2) // a version 2 capwatch kept the count with each scan
            raw_exec(file, "UPDATE scans SET caps = (SELECT count(*) FROM observations o WHERE o.scan = scans.seq)");
        {
            GrowthDb db = GrowthDb::open(file);
            CHECK(db.schema_version() == kGrowthDbVersion);
            CHECK(db.integrity() == "ok");
            if (from >= 1) {
                const auto scans = db.scans();
                REQUIRE(scans.size() == 2);
                CHECK(scans[0].mushrooms == 3); // backfilled by the step to version 2 (or kept since)
                CHECK(scans[1].mushrooms == 2);
                const auto h = db.history(1);
                REQUIRE(h.size() == 2);
                CHECK(h[1].diameter_mm == Approx(26.2));
                CHECK(h[1].outline_radius_mm.empty()); // none stored before outlines were
            }
            // And a new scan goes in on top, and a gap (version 3).
            CHECK(db.next_scan_number() == (from >= 1 ? 3 : 1));
            ScanRecord next = scan_record(3);
            db.store_scan(next, observations(3, 2), {}, {});
            CHECK(db.scans().back().mushrooms == 2);
            db.record_gap("2025-03-18T08:30:00Z", 1742286600.0, "rail: no GRBL banner");
            REQUIRE(db.gaps().size() == 1);
            CHECK(db.gaps()[0].reason == "rail: no GRBL banner");
            CHECK(db.next_scan_number() == 4);
        }
        // The migrated file opens read-only without another step.
        CHECK(GrowthDb::open(file, true).schema_version() == kGrowthDbVersion);
    }
}

TEST_CASE("growth db: cap outlines are kept to half a millimetre", "[db]") {
    const std::vector<double> radii = {10.0, 10.24, 10.26, 0.0, 127.5, 200.0, -3.0};
    const std::vector<double> back = decode_outline(encode_outline(radii));
    REQUIRE(back.size() == radii.size());
    CHECK(back[0] == 10.0);
    CHECK(back[1] == 10.0);
    CHECK(back[2] == 10.5);
    CHECK(back[3] == 0.0);
    CHECK(back[4] == 127.5);
    CHECK(back[5] == 127.5); // clamped to what a byte holds, not wrapped
    CHECK(back[6] == 0.0);

    TempDir dir("db");
    GrowthDb db = GrowthDb::open(dir / "growth.db");
    std::vector<ObservationRecord> obs = observations(1, 1);
    obs[0].outline = encode_outline({12.0, 12.5, 13.0, 11.5});
    db.store_scan(scan_record(1), obs, {}, {});
    const auto h = db.history(1);
    REQUIRE(h.size() == 1);
    CHECK(h[0].outline_radius_mm == std::vector<double>{12.0, 12.5, 13.0, 11.5});
}
