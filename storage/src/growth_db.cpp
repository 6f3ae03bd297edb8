#include "capwatch/storage/growth_db.h"

#include "capwatch/storage/atomic_dir.h"
#include "capwatch/storage/scan_export.h"

#include "capwatch/storage/crash_point.h"
#include "sqlite_statement.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <sstream>
#include <utility>

namespace capwatch::storage {
namespace fs = std::filesystem;

namespace {

// Millimetres are stored as integers of 0.1 mm: SQLite keeps small
// integers in 1-3 bytes where a REAL takes 8, which halves a year's file.
int64_t dmm(double mm) { return static_cast<int64_t>(std::llround(mm * 10.0)); }
double mm_of(int64_t d) { return static_cast<double>(d) / 10.0; }

// The schema, one step per version: steps[v] takes version v to v + 1.
const char* const kMigrations[] = {
    R"sql(
    CREATE TABLE scans (
      seq              INTEGER PRIMARY KEY,
      scan_id          TEXT NOT NULL UNIQUE,
      started_at       TEXT NOT NULL,
      finished_at      TEXT NOT NULL,
      started_s        REAL NOT NULL,
      status           TEXT NOT NULL CHECK (status IN ('ok', 'partial', 'failed')),
      reason           TEXT NOT NULL DEFAULT '',
      frames           INTEGER NOT NULL,
      timing_json      TEXT NOT NULL,
      pipeline_version TEXT NOT NULL,
      config_hash      TEXT NOT NULL,
      export_dir       TEXT NOT NULL
    );
    CREATE TABLE mushrooms (
      id         INTEGER PRIMARY KEY,
      first_scan INTEGER NOT NULL REFERENCES scans(seq),
      last_scan  INTEGER NOT NULL REFERENCES scans(seq),
      state      TEXT NOT NULL CHECK (state IN ('growing', 'ready', 'harvested', 'lost'))
    );
    CREATE INDEX mushrooms_by_state ON mushrooms(state);
    CREATE TABLE observations (
      mushroom_id    INTEGER NOT NULL REFERENCES mushrooms(id),
      scan           INTEGER NOT NULL REFERENCES scans(seq),
      x_dmm          INTEGER NOT NULL,
      y_dmm          INTEGER NOT NULL,
      diameter_dmm   INTEGER NOT NULL,
      feret_dmm      INTEGER NOT NULL,
      height_dmm     INTEGER NOT NULL,
      area_mm2       INTEGER NOT NULL,
      flatness_milli INTEGER NOT NULL,
      outline        BLOB,
      PRIMARY KEY (mushroom_id, scan)
    ) WITHOUT ROWID;
    CREATE TABLE events (
      id          INTEGER PRIMARY KEY,
      scan        INTEGER NOT NULL REFERENCES scans(seq),
      mushroom_id INTEGER NOT NULL REFERENCES mushrooms(id),
      kind        TEXT NOT NULL CHECK (kind IN ('appeared', 'harvested', 'missing', 'lost', 'refound'))
    );
    CREATE INDEX events_by_mushroom ON events(mushroom_id);
    )sql",
    // v2: each scan row carries its cap count. Counting observations per
    // scan walked the whole observations table (its key leads with the
    // mushroom), which a year's 16 million rows make seconds per scan.
    R"sql(
    ALTER TABLE scans ADD COLUMN caps INTEGER NOT NULL DEFAULT 0;
    UPDATE scans SET caps = (SELECT count(*) FROM observations o WHERE o.scan = scans.seq);
    )sql",
    // v3: slots the daemon did not scan (a device off, a scan that overran),
    // with the reason, so a gap in a history is explained.
    R"sql(
    CREATE TABLE gaps (
      id        INTEGER PRIMARY KEY,
      slot_at   TEXT NOT NULL,
      slot_s    REAL NOT NULL,
      reason    TEXT NOT NULL
    );
    CREATE INDEX gaps_by_time ON gaps(slot_s);
    )sql",
    // v4: each boot self-test with what passed and what failed, so a
    // restart loop is visible in the database, not only in the journal.
    R"sql(
    CREATE TABLE self_tests (
      id        INTEGER PRIMARY KEY,
      at        TEXT NOT NULL,
      ok        INTEGER NOT NULL CHECK (ok IN (0, 1)),
      passed    TEXT NOT NULL,
      failed    TEXT NOT NULL,
      version   TEXT NOT NULL
    );
    )sql",
    // v5: the public SQL interface (storage/README.md): views in
    // millimetres and ISO 8601 UTC times for sqlite3, pandas and Grafana.
    // The tables behind them may change in later versions; a v1_ view keeps
    // its columns and meaning, and an incompatible change adds v2_ beside it.
    R"sql(
    CREATE VIEW v1_scans AS
      SELECT scan_id, started_at, finished_at, status, reason, frames, caps,
             pipeline_version, export_dir
      FROM scans;
    CREATE VIEW v1_observations AS
      SELECT o.mushroom_id, s.scan_id, s.started_at AS observed_at,
             o.x_dmm / 10.0 AS x_mm, o.y_dmm / 10.0 AS y_mm,
             o.diameter_dmm / 10.0 AS diameter_mm, o.feret_dmm / 10.0 AS feret_mm,
             o.height_dmm / 10.0 AS height_mm, o.area_mm2 * 1.0 AS area_mm2,
             o.flatness_milli / 1000.0 AS flatness
      FROM observations o JOIN scans s ON s.seq = o.scan;
    CREATE VIEW v1_mushrooms AS
      SELECT m.id, m.state, m.state = 'ready' AS ready,
             f.scan_id AS first_scan_id, f.started_at AS first_seen_at,
             l.scan_id AS last_scan_id, l.started_at AS last_seen_at,
             (SELECT count(*) FROM observations c WHERE c.mushroom_id = m.id) AS observations,
             o.x_dmm / 10.0 AS x_mm, o.y_dmm / 10.0 AS y_mm,
             o.diameter_dmm / 10.0 AS diameter_mm, o.height_dmm / 10.0 AS height_mm,
             o.area_mm2 * 1.0 AS area_mm2, o.flatness_milli / 1000.0 AS flatness
      FROM mushrooms m
      JOIN scans f ON f.seq = m.first_scan
      JOIN scans l ON l.seq = m.last_scan
      LEFT JOIN observations o ON o.mushroom_id = m.id AND o.scan = m.last_scan;
    CREATE VIEW v1_events AS
      SELECT e.id, e.mushroom_id, e.kind, s.scan_id, s.started_at AS at
      FROM events e JOIN scans s ON s.seq = e.scan;
    CREATE VIEW v1_gaps AS
      SELECT slot_at, reason FROM gaps;
    )sql",
    // v6: the MQTT outbox (growth_db.h, OutboxMessage), written in a scan's
    // own transaction and emptied as the broker acknowledges. AUTOINCREMENT:
    // a sequence number is never reused, so the order holds across restarts.
    R"sql(
    CREATE TABLE outbox (
      seq       INTEGER PRIMARY KEY AUTOINCREMENT,
      msg_id    TEXT NOT NULL UNIQUE,
      kind      TEXT NOT NULL CHECK (kind IN ('scan', 'harvest', 'event')),
      topic     TEXT NOT NULL,
      payload   BLOB NOT NULL,
      qos       INTEGER NOT NULL CHECK (qos IN (0, 1, 2)),
      retain    INTEGER NOT NULL CHECK (retain IN (0, 1))
    );
    CREATE TABLE outbox_counters (
      name  TEXT PRIMARY KEY,
      value INTEGER NOT NULL
    );
    INSERT INTO outbox_counters (name, value) VALUES ('sent', 0), ('dropped_scans', 0), ('superseded', 0);
    )sql",
    // v7: the daemon's runs, so the time it was not running (killed, power
    // lost, stopped) is a gap with a start and an end; whether the clock was
    // synchronised when a scan began (a Jetson without an RTC battery boots
    // with a stale clock until NTP answers).
    R"sql(
    ALTER TABLE gaps ADD COLUMN ended_at TEXT;
    ALTER TABLE gaps ADD COLUMN ended_s REAL;
    ALTER TABLE scans ADD COLUMN clock_synced INTEGER CHECK (clock_synced IN (0, 1));
    CREATE TABLE runs (
      id          INTEGER PRIMARY KEY,
      started_at  TEXT NOT NULL,
      started_s   REAL NOT NULL,
      alive_at    TEXT NOT NULL,
      alive_s     REAL NOT NULL,
      stopped_at  TEXT,
      stopped_s   REAL,
      version     TEXT NOT NULL
    );
    DROP VIEW v1_gaps;
    CREATE VIEW v1_gaps AS
      SELECT slot_at, reason, ended_at FROM gaps;
    DROP VIEW v1_scans;
    CREATE VIEW v1_scans AS
      SELECT scan_id, started_at, finished_at, status, reason, frames, caps,
             pipeline_version, export_dir, clock_synced
      FROM scans;
    )sql",
    // v8: whether each scan's mosaic passed the stitcher's rig gate
    // (pipeline::rig_concern): a knocked camera or a slipped match shows
    // here and in /api/v1/status, not only in the export's stitch.json.
    R"sql(
    ALTER TABLE scans ADD COLUMN geometry TEXT CHECK (geometry IN ('ok', 'suspect'));
    ALTER TABLE scans ADD COLUMN geometry_note TEXT NOT NULL DEFAULT '';
    DROP VIEW v1_scans;
    CREATE VIEW v1_scans AS
      SELECT scan_id, started_at, finished_at, status, reason, frames, caps,
             pipeline_version, export_dir, clock_synced, geometry, geometry_note
      FROM scans;
    )sql",
};
static_assert(std::size(kMigrations) == kGrowthDbVersion);

} // namespace

std::span<const char* const> detail::migration_steps() { return kMigrations; }

GrowthDb::GrowthDb(GrowthDb&&) noexcept = default;
GrowthDb& GrowthDb::operator=(GrowthDb&&) noexcept = default;
GrowthDb::~GrowthDb() = default;

void GrowthDb::exec(const char* sql) const {
    char* message = nullptr;
    if (sqlite3_exec(m_handle->db, sql, nullptr, nullptr, &message) != SQLITE_OK) {
        const std::string text = message ? message : sqlite3_errmsg(m_handle->db);
        sqlite3_free(message);
        throw_db_error(m_handle->db, m_file, text);
    }
}

int GrowthDb::schema_version() const {
    Statement s(m_handle->db, "PRAGMA user_version", m_file);
    return s.step() ? static_cast<int>(s.integer(0)) : 0;
}

GrowthDb GrowthDb::open(const fs::path& file, bool read_only) {
    GrowthDb g;
    g.m_file = file;
    g.m_handle = std::make_unique<Handle>();
    std::error_code ec;
    if (read_only && !fs::exists(file, ec))
        throw DbError(file.string() + ": no such database");
    const int flags = read_only ? SQLITE_OPEN_READONLY : (SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE);
    if (sqlite3_open_v2(file.string().c_str(), &g.m_handle->db, flags | SQLITE_OPEN_NOMUTEX, nullptr) != SQLITE_OK)
        throw DbError(file.string() + ": cannot open: " +
                      (g.m_handle->db ? sqlite3_errmsg(g.m_handle->db) : "out of memory"));
    sqlite3_busy_timeout(g.m_handle->db, kBusyTimeoutMs);
    sqlite3_extended_result_codes(g.m_handle->db, 1);
    // The first read tells a database from any other file.
    int version = 0;
    try {
        version = g.schema_version();
        Statement probe(g.m_handle->db, "SELECT count(*) FROM sqlite_master", file);
        probe.step();
    } catch (const DbLocked&) {
        throw;
    } catch (const DbError& e) {
        throw DbError(file.string() + ": not a capwatch growth database (" + e.what() + ")");
    }
    if (version > kGrowthDbVersion)
        throw DbError(file.string() + ": schema version " + std::to_string(version) +
                      " is newer than this capwatch knows (" + std::to_string(kGrowthDbVersion) +
                      "); use a newer capwatch");
    g.exec("PRAGMA foreign_keys = ON");
    if (read_only) {
        if (version < kGrowthDbVersion)
            throw DbError(file.string() + ": schema version " + std::to_string(version) +
                          " needs migrating; open it writable once");
        return g;
    }
    if (sqlite3_db_readonly(g.m_handle->db, "main") == 1)
        throw DbError(file.string() + ": the database is read-only (file or folder permissions)");
    g.exec("PRAGMA journal_mode = WAL");
    g.exec("PRAGMA synchronous = FULL");
    g.migrate();
    return g;
}

void GrowthDb::migrate() {
    for (int v = schema_version(); v < kGrowthDbVersion; ++v) {
        exec("BEGIN IMMEDIATE");
        try {
            exec(kMigrations[v]);
            exec(("PRAGMA user_version = " + std::to_string(v + 1)).c_str());
            exec("COMMIT");
        } catch (...) {
            sqlite3_exec(m_handle->db, "ROLLBACK", nullptr, nullptr, nullptr);
            throw;
        }
    }
}

bool GrowthDb::has_scan(const std::string& scan_id) const {
    Statement s(m_handle->db, "SELECT 1 FROM scans WHERE scan_id = ?", m_file);
    s.bind(1, scan_id);
    return s.step();
}

void GrowthDb::store_scan(const ScanRecord& scan, const std::vector<ObservationRecord>& observations,
                          const std::vector<EventRecord>& events, const std::vector<MushroomState>& states,
                          const OutboxBuilder& outbox) {
    sqlite3* db = m_handle->db;
    exec("BEGIN IMMEDIATE");
    try {
        Statement add_scan(db,
                           "INSERT INTO scans (scan_id, started_at, finished_at, started_s, status, reason, frames, "
                           "timing_json, pipeline_version, config_hash, export_dir, clock_synced, geometry, geometry_note) "
                           "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                           m_file);
        add_scan.bind(1, scan.scan_id).bind(2, scan.started_at).bind(3, scan.finished_at).bind(4, scan.started_s);
        add_scan.bind(5, scan.status).bind(6, scan.reason).bind(7, scan.frames).bind(8, scan.timing_json);
        add_scan.bind(9, scan.pipeline_version).bind(10, scan.config_hash).bind(11, scan.export_dir);
        if (scan.clock_synced)
            add_scan.bind(12, *scan.clock_synced ? 1 : 0);
        else
            add_scan.bind_null(12);
        if (scan.geometry.empty())
            add_scan.bind_null(13);
        else
            add_scan.bind(13, scan.geometry);
        add_scan.bind(14, scan.geometry_note);
        add_scan.run();
        const int64_t seq = sqlite3_last_insert_rowid(db);
        {
            Statement count(db, "UPDATE scans SET caps = ? WHERE seq = ?", m_file);
            count.bind(1, static_cast<int64_t>(observations.size())).bind(2, seq);
            count.run();
        }

        Statement add_mushroom(db,
                               "INSERT INTO mushrooms (id, first_scan, last_scan, state) VALUES (?, ?, ?, 'growing') "
                               "ON CONFLICT(id) DO UPDATE SET last_scan = excluded.last_scan",
                               m_file);
        Statement add_obs(db,
                          "INSERT INTO observations (mushroom_id, scan, x_dmm, y_dmm, diameter_dmm, feret_dmm, "
                          "height_dmm, area_mm2, flatness_milli, outline) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                          m_file);
        for (const ObservationRecord& o : observations) {
            add_mushroom.bind(1, o.mushroom_id).bind(2, seq).bind(3, seq);
            add_mushroom.run();
            add_obs.bind(1, o.mushroom_id).bind(2, seq).bind(3, dmm(o.x_mm)).bind(4, dmm(o.y_mm));
            add_obs.bind(5, dmm(o.diameter_mm)).bind(6, dmm(o.feret_mm)).bind(7, dmm(o.height_mm));
            add_obs.bind(8, static_cast<int64_t>(std::llround(o.area_mm2)));
            add_obs.bind(9, static_cast<int64_t>(std::llround(o.flatness * 1000.0))).bind(10, o.outline);
            add_obs.run();
        }
        Statement add_event(db, "INSERT INTO events (scan, mushroom_id, kind) VALUES (?, ?, ?)", m_file);
        for (const EventRecord& e : events) {
            add_event.bind(1, seq).bind(2, e.mushroom_id).bind(3, e.kind);
            add_event.run();
        }
        Statement set_state(db, "UPDATE mushrooms SET state = ? WHERE id = ?", m_file);
        for (const MushroomState& m : states) {
            set_state.bind(1, m.state).bind(2, m.id);
            set_state.run();
        }
        if (outbox)
            enqueue_outbox(outbox());
        crash_point("db.before_commit");
        exec("COMMIT");
    } catch (...) {
        sqlite3_exec(db, "ROLLBACK", nullptr, nullptr, nullptr); // nothing of the scan stays
        throw;
    }
}

namespace {

constexpr const char* kMushroomColumns =
    "SELECT m.id, m.state, f.started_at, l.started_at, l.started_s, o.diameter_dmm, o.height_dmm, o.flatness_milli, "
    "o.x_dmm, o.y_dmm, (SELECT count(*) FROM observations c WHERE c.mushroom_id = m.id) "
    "FROM mushrooms m JOIN scans f ON f.seq = m.first_scan JOIN scans l ON l.seq = m.last_scan "
    "LEFT JOIN observations o ON o.mushroom_id = m.id AND o.scan = m.last_scan ";

MushroomRow mushroom_of(const Statement& s) {
    MushroomRow r;
    r.id = static_cast<int>(s.integer(0));
    r.state = s.text(1);
    r.first_seen = s.text(2);
    r.last_seen = s.text(3);
    r.last_seen_s = s.real(4);
    r.diameter_mm = mm_of(s.integer(5));
    r.height_mm = mm_of(s.integer(6));
    r.flatness = static_cast<double>(s.integer(7)) / 1000.0;
    r.x_mm = mm_of(s.integer(8));
    r.y_mm = mm_of(s.integer(9));
    r.observations = static_cast<int>(s.integer(10));
    return r;
}

} // namespace

std::vector<MushroomRow> GrowthDb::mushrooms(const std::optional<std::string>& state) const {
    return mushrooms(state, 0, -1);
}

std::vector<MushroomRow> GrowthDb::mushrooms(const std::optional<std::string>& state, int after_id, int limit) const {
    const std::string sql = std::string(kMushroomColumns) + "WHERE m.id > ? " + (state ? "AND m.state = ? " : "") +
                            "ORDER BY m.id LIMIT ?";
    Statement s(m_handle->db, sql.c_str(), m_file);
    s.bind(1, after_id);
    int next = 2;
    if (state)
        s.bind(next++, *state);
    s.bind(next, limit);
    std::vector<MushroomRow> out;
    while (s.step())
        out.push_back(mushroom_of(s));
    return out;
}

std::vector<MushroomRow> GrowthDb::open_mushrooms() const {
    std::vector<MushroomRow> out = mushrooms(std::string("growing"));
    for (MushroomRow& r : mushrooms(std::string("ready")))
        out.push_back(std::move(r));
    return out;
}

namespace {

// One mushroom's observations with their scans' times; ORDER BY follows.
constexpr const char* kObservationColumns =
    "SELECT s.scan_id, s.started_at, s.started_s, o.x_dmm, o.y_dmm, o.diameter_dmm, o.feret_dmm, "
    "o.height_dmm, o.area_mm2, o.flatness_milli, o.outline FROM observations o JOIN scans s ON s.seq = o.scan "
    "WHERE o.mushroom_id = ? ";

ObservationRow observation_of(Statement& s) {
    ObservationRow r;
    r.scan_id = s.text(0);
    r.started_at = s.text(1);
    r.started_s = s.real(2);
    r.x_mm = mm_of(s.integer(3));
    r.y_mm = mm_of(s.integer(4));
    r.diameter_mm = mm_of(s.integer(5));
    r.feret_mm = mm_of(s.integer(6));
    r.height_mm = mm_of(s.integer(7));
    r.area_mm2 = static_cast<double>(s.integer(8));
    r.flatness = static_cast<double>(s.integer(9)) / 1000.0;
    r.outline_radius_mm = decode_outline(s.blob(10));
    return r;
}

} // namespace

std::vector<ObservationRow> GrowthDb::history(int mushroom_id) const {
    {
        Statement exists(m_handle->db, "SELECT 1 FROM mushrooms WHERE id = ?", m_file);
        exists.bind(1, mushroom_id);
        if (!exists.step())
            throw NotFound("no mushroom " + std::to_string(mushroom_id) + " in " + m_file.string());
    }
    Statement s(m_handle->db, (std::string(kObservationColumns) + "ORDER BY o.scan").c_str(), m_file);
    s.bind(1, mushroom_id);
    std::vector<ObservationRow> out;
    while (s.step())
        out.push_back(observation_of(s));
    return out;
}

std::vector<ObservationRow> GrowthDb::recent_history(int mushroom_id, double window_s) const {
    Statement s(m_handle->db, (std::string(kObservationColumns) + "ORDER BY o.scan DESC").c_str(), m_file);
    s.bind(1, mushroom_id);
    std::vector<ObservationRow> out;
    while (s.step()) {
        ObservationRow r = observation_of(s);
        if (!out.empty() && r.started_s < out.front().started_s - window_s)
            break;
        out.push_back(std::move(r));
    }
    std::reverse(out.begin(), out.end());
    return out;
}

namespace {

constexpr const char* kScanColumns =
    "SELECT s.scan_id, s.started_at, s.finished_at, s.status, s.reason, s.frames, s.timing_json, s.caps, s.seq, "
    "coalesce(s.geometry, ''), s.geometry_note FROM scans s ";

ScanRow scan_of(const Statement& s) {
    ScanRow r;
    r.scan_id = s.text(0);
    r.started_at = s.text(1);
    r.finished_at = s.text(2);
    r.status = s.text(3);
    r.reason = s.text(4);
    r.frames = static_cast<int>(s.integer(5));
    r.timing_json = s.text(6);
    r.mushrooms = static_cast<int>(s.integer(7));
    r.geometry = s.text(9);
    r.geometry_note = s.text(10);
    return r;
}

} // namespace

std::vector<ScanRow> GrowthDb::scans(int last) const {
    const std::string sql =
        std::string("SELECT * FROM (") + kScanColumns + "ORDER BY s.seq DESC LIMIT ?) ORDER BY 9";
    Statement s(m_handle->db, sql.c_str(), m_file);
    s.bind(1, last > 0 ? static_cast<int64_t>(last) : int64_t(-1));
    std::vector<ScanRow> out;
    while (s.step())
        out.push_back(scan_of(s));
    return out;
}

std::vector<ScanRow> GrowthDb::scans_before(const std::string& before_scan_id, int limit) const {
    const std::string sql = std::string(kScanColumns) +
                            "WHERE ?1 = '' OR s.seq < (SELECT seq FROM scans WHERE scan_id = ?1) "
                            "ORDER BY s.seq DESC LIMIT ?2";
    Statement s(m_handle->db, sql.c_str(), m_file);
    s.bind(1, before_scan_id).bind(2, static_cast<int64_t>(limit));
    std::vector<ScanRow> out;
    while (s.step())
        out.push_back(scan_of(s));
    return out;
}

std::optional<ScanRow> GrowthDb::scan(const std::string& scan_id) const {
    const std::string sql = std::string(kScanColumns) + "WHERE s.scan_id = ?";
    Statement s(m_handle->db, sql.c_str(), m_file);
    s.bind(1, scan_id);
    if (!s.step())
        return std::nullopt;
    return scan_of(s);
}

std::optional<MushroomRow> GrowthDb::mushroom(int id) const {
    const std::string sql = std::string(kMushroomColumns) + "WHERE m.id = ?";
    Statement s(m_handle->db, sql.c_str(), m_file);
    s.bind(1, static_cast<int64_t>(id));
    if (!s.step())
        return std::nullopt;
    return mushroom_of(s);
}

std::vector<std::pair<std::string, long>> GrowthDb::counts(const std::string& what) const {
    // Two fixed statements: the column is never text from a caller.
    const char* sql = what == "scans" ? "SELECT status, count(*) FROM scans GROUP BY status ORDER BY status"
                                      : "SELECT state, count(*) FROM mushrooms GROUP BY state ORDER BY state";
    Statement s(m_handle->db, sql, m_file);
    std::vector<std::pair<std::string, long>> out;
    while (s.step())
        out.emplace_back(s.text(0), static_cast<long>(s.integer(1)));
    return out;
}

int GrowthDb::max_mushroom_id() const {
    Statement s(m_handle->db, "SELECT coalesce(max(id), 0) FROM mushrooms", m_file);
    return s.step() ? static_cast<int>(s.integer(0)) : 0;
}

std::vector<std::pair<std::string, long>> GrowthDb::export_csv(const fs::path& dir) const {
    // Column lists, mm columns converted from their stored 0.1 mm.
    const std::pair<const char*, const char*> tables[] = {
        {"scans.csv", "SELECT scan_id, started_at, finished_at, status, reason, frames, timing_json, pipeline_version, "
                      "config_hash, export_dir FROM scans ORDER BY seq"},
        {"mushrooms.csv", "SELECT m.id, m.state, f.scan_id AS first_scan, l.scan_id AS last_scan FROM mushrooms m "
                          "JOIN scans f ON f.seq = m.first_scan JOIN scans l ON l.seq = m.last_scan ORDER BY m.id"},
        {"observations.csv",
         "SELECT o.mushroom_id, s.scan_id, s.started_at, o.x_dmm / 10.0 AS x_mm, o.y_dmm / 10.0 AS y_mm, "
         "o.diameter_dmm / 10.0 AS diameter_mm, o.feret_dmm / 10.0 AS feret_mm, o.height_dmm / 10.0 AS height_mm, "
         "o.area_mm2, o.flatness_milli / 1000.0 AS flatness, o.outline AS outline_radius_mm FROM observations o "
         "JOIN scans s ON s.seq = o.scan ORDER BY o.scan, o.mushroom_id"},
        {"events.csv", "SELECT s.scan_id, e.mushroom_id, e.kind FROM events e JOIN scans s ON s.seq = e.scan "
                       "ORDER BY e.id"},
    };
    StagedOutput out(dir);
    std::vector<std::pair<std::string, long>> counts;
    for (const auto& [name, sql] : tables) {
        Statement s(m_handle->db, sql, m_file);
        std::ostringstream csv;
        long rows = 0;
        bool header = false;
        std::vector<char> is_outline;
        while (s.step()) {
            const int n = s.columns();
            if (!header) {
                for (int c = 0; c < n; ++c) {
                    csv << (c ? "," : "") << s.column_name(c);
                    is_outline.push_back(s.column_name(c) == "outline_radius_mm");
                }
                csv << "\n";
                header = true;
            }
            for (int c = 0; c < n; ++c) {
                csv << (c ? "," : "");
                if (is_outline[static_cast<size_t>(c)]) {
                    // The stored bytes as radii in mm, space-separated: one
                    // field a spreadsheet keeps whole and a script splits.
                    std::string radii;
                    char buf[16];
                    for (const double r : decode_outline(s.blob(c))) {
                        std::snprintf(buf, sizeof buf, "%s%.1f", radii.empty() ? "" : " ", r);
                        radii += buf;
                    }
                    csv << radii;
                } else {
                    csv << csv_field(s.text(c));
                }
            }
            csv << "\n";
            ++rows;
        }
        if (!header) // an empty table still gets its header
            csv << s.header_line() << "\n";
        out.write_text(name, csv.str());
        counts.emplace_back(name, rows);
    }
    out.commit();
    return counts;
}

std::vector<uint8_t> encode_outline(const std::vector<double>& radius_mm) {
    std::vector<uint8_t> bytes;
    bytes.reserve(radius_mm.size());
    for (const double r : radius_mm)
        bytes.push_back(static_cast<uint8_t>(std::clamp(std::lround(r / kOutlineUnitMm), 0L, 255L)));
    return bytes;
}

std::vector<double> decode_outline(const std::vector<uint8_t>& bytes) {
    std::vector<double> radius_mm;
    radius_mm.reserve(bytes.size());
    for (const uint8_t b : bytes)
        radius_mm.push_back(b * kOutlineUnitMm);
    return radius_mm;
}

void GrowthDb::set_max_pages(long pages) {
    exec(("PRAGMA max_page_count = " + std::to_string(pages)).c_str());
}

std::string GrowthDb::integrity() const {
    Statement s(m_handle->db, "PRAGMA integrity_check", m_file);
    return s.step() ? s.text(0) : "";
}

namespace {

std::string joined_lines(const std::vector<std::string>& lines) {
    std::string s;
    for (const auto& l : lines)
        s += (s.empty() ? "" : "\n") + l;
    return s;
}

std::vector<std::string> split_lines(const std::string& text) {
    std::vector<std::string> out;
    size_t start = 0;
    while (start < text.size()) {
        const size_t end = std::min(text.find('\n', start), text.size());
        out.push_back(text.substr(start, end - start));
        start = end + 1;
    }
    return out;
}

} // namespace

void GrowthDb::record_self_test(const SelfTestRow& row) {
    Statement s(m_handle->db, "INSERT INTO self_tests (at, ok, passed, failed, version) VALUES (?, ?, ?, ?, ?)", m_file);
    s.bind(1, row.at).bind(2, int64_t(row.ok ? 1 : 0)).bind(3, joined_lines(row.passed)).bind(4, joined_lines(row.failed));
    s.bind(5, row.version);
    s.run();
}

std::vector<SelfTestRow> GrowthDb::self_tests(int last) const {
    Statement s(m_handle->db,
                "SELECT * FROM (SELECT at, ok, passed, failed, version, id FROM self_tests ORDER BY id DESC LIMIT ?) "
                "ORDER BY 6",
                m_file);
    s.bind(1, last > 0 ? static_cast<int64_t>(last) : int64_t(-1));
    std::vector<SelfTestRow> out;
    while (s.step())
        out.push_back({s.text(0), s.integer(1) != 0, split_lines(s.text(2)), split_lines(s.text(3)), s.text(4)});
    return out;
}

std::optional<std::pair<double, double>> GrowthDb::scan_time_range() const {
    Statement s(m_handle->db, "SELECT min(started_s), max(started_s), count(*) FROM scans", m_file);
    if (!s.step() || s.integer(2) == 0)
        return std::nullopt;
    return std::make_pair(s.real(0), s.real(1));
}

long long GrowthDb::next_scan_number() const {
    // Scan ids are decimal sequence numbers; the daemon goes on from the
    // highest, whether a replay or the daemon stored it.
    Statement s(m_handle->db, "SELECT coalesce(max(CAST(scan_id AS INTEGER)), 0) FROM scans", m_file);
    return s.step() ? static_cast<long long>(s.integer(0)) + 1 : 1;
}

long GrowthDb::observation_count() const {
    Statement s(m_handle->db, "SELECT count(*) FROM observations", m_file);
    return s.step() ? static_cast<long>(s.integer(0)) : 0;
}

} // namespace capwatch::storage
