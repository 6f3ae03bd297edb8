#pragma once
// The growth database: every scan, every mushroom, one observation per
// mushroom per scan, and the events between. SQLite, one file.
//
// Durability: WAL journal, foreign keys on, synchronous=FULL (a scan every
// 10 minutes can afford an fsync), a busy timeout for readers beside the
// daemon. Everything for one scan commits in one transaction with its scan
// row, so a power cut leaves the whole scan or none of it. The schema is
// versioned by PRAGMA user_version and migrated one step at a time, each
// step in its own transaction. Statements are prepared with bound values
// only. Errors throw DbError naming the file and what SQLite said.

#include "capwatch/storage/errors.h"

#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <utility>
#include <vector>

struct sqlite3;
struct sqlite3_stmt;

namespace capwatch::storage {

class DbError : public std::runtime_error {
public:
    using std::runtime_error::runtime_error;
};

// Another process held the database locked past the busy timeout (5 s).
class DbLocked : public DbError {
public:
    using DbError::DbError;
};

// The disk (or the page limit, set_max_pages) is full: SQLITE_FULL.
class DbFull : public DbError {
public:
    using DbError::DbError;
};

// Asked for something that is not there (an unknown mushroom id).
class NotFound : public std::runtime_error {
public:
    using std::runtime_error::runtime_error;
};

inline constexpr int kGrowthDbVersion = 8;

struct ScanRecord {
    std::string scan_id;          // as in the capture set
    std::string started_at;       // ISO 8601 UTC
    std::string finished_at;
    double started_s = 0;         // the same as seconds since the epoch, for arithmetic
    std::string status = "ok";    // ok | partial | failed
    std::string reason;           // why, unless ok
    int frames = 0;
    std::string timing_json;      // timing_ms as in scan.json
    std::string pipeline_version;
    std::string config_hash;
    std::string export_dir;       // where its scan export was written
    // Whether the system clock was synchronised (NTP) when the scan began;
    // empty when the daemon could not tell.
    std::optional<bool> clock_synced;
    // Whether the mosaic's geometry passed the stitcher's rig gate ("ok",
    // "suspect"; empty: not judged, as for a failed scan), and why not.
    std::string geometry;
    std::string geometry_note;
};

struct ObservationRecord {
    int mushroom_id = 0;
    double x_mm = 0, y_mm = 0;
    double diameter_mm = 0, feret_mm = 0, height_mm = 0, area_mm2 = 0, flatness = 0;
    std::vector<uint8_t> outline; // compact outline: encode_outline() of the radii per sector
};

// A cap outline's radii (mm, one per sector) as one byte each, in 0.5 mm
// units up to 127.5 mm: 16 bytes a cap (16 sectors), 0.26 GB of a year's
// 16 million observations.
inline constexpr double kOutlineUnitMm = 0.5;
std::vector<uint8_t> encode_outline(const std::vector<double>& radius_mm);
std::vector<double> decode_outline(const std::vector<uint8_t>& bytes);

namespace detail {
// The schema's steps: step v takes version v to v + 1. For tests that build
// a database as an older capwatch left it.
std::span<const char* const> migration_steps();
} // namespace detail

struct EventRecord {
    int mushroom_id = 0;
    std::string kind;             // appeared | harvested | missing | lost | refound
};

struct MushroomState {
    int id = 0;
    std::string state;            // growing | ready | harvested | lost
};

struct MushroomRow {
    int id = 0;
    std::string state;
    std::string first_seen, last_seen;   // scan start times
    double last_seen_s = 0;
    double diameter_mm = 0, height_mm = 0, flatness = 0;  // latest observation
    double x_mm = 0, y_mm = 0;
    int observations = 0;
};

struct ObservationRow {
    std::string scan_id, started_at;
    double started_s = 0;
    double x_mm = 0, y_mm = 0, diameter_mm = 0, feret_mm = 0, height_mm = 0, area_mm2 = 0, flatness = 0;
    std::vector<double> outline_radius_mm; // around (x_mm, y_mm); empty when none was stored
};

struct ScanRow {
    std::string scan_id, started_at, finished_at, status, reason;
    int frames = 0, mushrooms = 0;
    std::string timing_json;
    std::string geometry, geometry_note; // ScanRecord's
};

// Time that was not scanned, and why: one slot (ended_at empty), or a span
// such as the daemon not running, from its last sign of life to its
// restart.
struct GapRow {
    std::string slot_at, reason;
    double slot_s = 0;
    std::string ended_at;
    double ended_s = 0; // slot_s when ended_at is empty
};

// A moment as the database keeps it: seconds since the epoch for
// arithmetic, ISO 8601 UTC for people.
struct Instant {
    double s = 0;
    std::string at;
};

// One start of capwatchd, as the database records it (begin_run).
struct RunStart {
    int64_t run_id = 0;
    // The gap since the previous run's last sign of life, when there was a
    // previous run; stored with the reason "daemon not running".
    std::optional<GapRow> downtime;
    bool previous_stopped_cleanly = false;
};

// One boot self-test of capwatchd.
struct SelfTestRow {
    std::string at;                          // ISO 8601 UTC
    bool ok = false;
    std::vector<std::string> passed, failed; // one line per check
    std::string version;                     // capwatch's
};

// One message waiting to leave for the MQTT broker. The outbox lives in the
// growth database so that a scan and the messages that describe it commit
// in one transaction: a crash can neither publish a scan that was not
// stored nor store one that is never published. Payloads are opaque here.
struct OutboxMessage {
    int64_t seq = 0;              // the outbox's order (never reused)
    std::string msg_id;           // unique: "<room>/<scan_id>/<n>"
    std::string kind;             // scan | harvest | event
    std::string topic, payload;
    int qos = 1;
    bool retain = false;
};

struct OutboxStats {
    long pending = 0;
    long long pending_bytes = 0;
    long long sent = 0;            // deleted on the broker's PUBACK
    long long dropped_scans = 0;   // per-scan summaries dropped over the byte budget
    long long superseded = 0;      // unsent retained harvest lists replaced by a newer one
};

// Builds a scan's messages inside its transaction, after its rows are
// written: the builder reads this connection, which sees them.
using OutboxBuilder = std::function<std::vector<OutboxMessage>()>;

class GrowthDb {
public:
    // Opens (creating and migrating when writable) the database at `file`.
    // Throws DbError: not SQLite, a newer schema than this build knows, or
    // a file that cannot be opened.
    static GrowthDb open(const std::filesystem::path& file, bool read_only = false);
    GrowthDb(GrowthDb&&) noexcept;
    GrowthDb& operator=(GrowthDb&&) noexcept;
    ~GrowthDb();

    int schema_version() const;
    const std::filesystem::path& file() const { return m_file; }

    bool has_scan(const std::string& scan_id) const;
    // One transaction: the scan, its observations, events and the states of
    // the mushrooms it touched. New mushroom ids are created as needed.
    // With `outbox`, the messages it builds join the same transaction.
    void store_scan(const ScanRecord& scan, const std::vector<ObservationRecord>& observations,
                    const std::vector<EventRecord>& events, const std::vector<MushroomState>& states,
                    const OutboxBuilder& outbox = {});

    // The outbox, oldest first: up to `limit` messages after `after_seq`.
    std::vector<OutboxMessage> outbox_after(int64_t after_seq, int limit) const;
    // The broker acknowledged them (PUBACK): gone, and counted as sent, in
    // one transaction.
    void outbox_delete(const std::vector<int64_t>& seqs);
    OutboxStats outbox_stats() const;
    // Past this many payload bytes (0: no limit) each store drops the oldest
    // per-scan summaries first; events and the newest harvest list are
    // never dropped.
    void set_outbox_budget(long long bytes) { m_outbox_budget_bytes = bytes; }

    std::vector<MushroomRow> mushrooms(const std::optional<std::string>& state = std::nullopt) const;
    // A page of them: ids above `after_id`, at most `limit` (-1: all), by id.
    std::vector<MushroomRow> mushrooms(const std::optional<std::string>& state, int after_id, int limit) const;
    std::vector<ObservationRow> history(int mushroom_id) const; // throws NotFound
    // The tail of history(): the observations within `window_s` of the
    // last one, oldest first (read newest first off the index, so a
    // year-old mushroom costs what a day-old one does). Empty when none.
    std::vector<ObservationRow> recent_history(int mushroom_id, double window_s) const;
    std::vector<ScanRow> scans(int last = 0) const;             // all when 0, newest last
    // Up to `limit` scans before `before_scan_id` (all when empty), newest first: pages for the API.
    std::vector<ScanRow> scans_before(const std::string& before_scan_id, int limit) const;
    std::optional<ScanRow> scan(const std::string& scan_id) const;
    std::optional<MushroomRow> mushroom(int id) const;
    // Rows per scan status ("scans") or per mushroom state ("mushrooms").
    std::vector<std::pair<std::string, long>> counts(const std::string& what) const;
    // Open tracks to resume a tracker: growing or ready mushrooms with their
    // last observation and scans since (by the scan count).
    std::vector<MushroomRow> open_mushrooms() const;
    int max_mushroom_id() const;
    long observation_count() const;
    // A schedule slot that was not scanned, and why.
    void record_gap(const std::string& slot_at, double slot_s, const std::string& reason);
    void record_gap(const GapRow& gap);
    std::vector<GapRow> gaps(int last = 0) const;  // all when 0, newest last
    // capwatchd started `at`: a run is
    // recorded and, in the same transaction, the time since the previous
    // run's last sign of life as a gap "daemon not running". A clock behind
    // that sign of life (a Jetson booted without its RTC battery) ends the
    // gap where it began, never before.
    RunStart begin_run(const Instant& at, const std::string& version);
    // Signs of life, so a run that is killed ends where it was last seen.
    void mark_alive(int64_t run_id, const Instant& at);
    void end_run(int64_t run_id, const Instant& at); // a clean stop
    void record_self_test(const SelfTestRow& row);
    std::vector<SelfTestRow> self_tests(int last = 0) const; // all when 0, newest last
    // The first and the last scan's start (seconds since the epoch); empty
    // when no scan is stored.
    std::optional<std::pair<double, double>> scan_time_range() const;
    // The sequence number the next scan takes (one past the highest scan_id).
    long long next_scan_number() const;
    // Caps the file at `pages` database pages, so a write past it fails as
    // on a full disk (SQLITE_FULL). For tests, and for a hard size limit.
    void set_max_pages(long pages);
    // The whole database as CSV files in `dir` (scans, mushrooms,
    // observations, events), millimetres as mm. Written whole or not at all.
    // Returns the rows written per file.
    std::vector<std::pair<std::string, long>> export_csv(const std::filesystem::path& dir) const;
    // PRAGMA integrity_check: "ok" when sound.
    std::string integrity() const;

private:
    GrowthDb() = default;
    void exec(const char* sql) const;
    void migrate();
    // Inside store_scan's transaction.
    void enqueue_outbox(const std::vector<OutboxMessage>& messages);

    long long m_outbox_budget_bytes = 0;

    struct Handle;
    std::unique_ptr<Handle> m_handle;
    std::filesystem::path m_file;
};

} // namespace capwatch::storage
