#pragma once
// The farm's store: every room's scans, caps, events and status in one
// PostgreSQL database, fed from the broker by `capwatch farm ingest`.
//
// Writes are idempotent: each message is recorded by (room, msg_id) in the
// same transaction as what it carries, so a message delivered twice (MQTT
// QoS 1 is at least once) changes nothing the second time. Current state
// (a room's status, a cap's latest measurements) only moves forward in
// time, so a late duplicate or an old message replayed cannot roll it back.
// The schema is versioned in farm_meta and migrated one step at a time.
// libpq's C API is used directly; a thin RAII layer is all it needs.

#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

struct pg_conn;

namespace capwatch::storage {

class FarmDbError : public std::runtime_error {
public:
    using std::runtime_error::runtime_error;
};

inline constexpr int kFarmDbVersion = 1;

// Times are ISO 8601 UTC text, as in the payloads.
struct FarmCap {
    int id = 0;
    std::string state;                       // growing | ready
    double x_mm = 0, y_mm = 0, diameter_mm = 0, height_mm = 0;
    double growth_mm_per_h = 0;
    std::optional<double> hours_to_ready;    // at the scan's time; empty when not growing
    bool seen = false;                       // observed in this scan (else carried from an earlier one)
};

struct FarmScan {
    std::string room, msg_id, scan_id, started_at, status, reason;
    int frames = 0;
    std::vector<FarmCap> caps;               // every cap on the bed after this scan
};

struct FarmEvent {
    std::string room, msg_id, scan_id, at, kind; // appeared | ready | harvested | lost | refound
    int mushroom_id = 0;
    std::optional<FarmCap> mushroom;          // its latest measurements
};

struct FarmStatus {
    std::string room, msg_id, state, at;       // state: online | offline
    std::string last_scan_id, last_scan_at, last_scan_status, next_scan_at;
    int caps_on_bed = 0, ready_now = 0;
    bool rig_ok = true;
    std::string rig_problem;
};

struct FarmHarvest {
    std::string room, msg_id, scan_id, at;
    std::vector<int> ready_ids;               // in rail order
};

// Per room: what the pickers meet.
struct PlanRow {
    std::string room;
    long ready_now = 0;
    long within_6h = 0, within_12h = 0, within_24h = 0; // growing caps forecast ready within so many hours
};

struct RoomRow {
    std::string room, state, last_scan_id, last_scan_status, last_scan_at, next_scan_at, rig_problem;
    std::string last_heard;                   // when the farm last received anything from the room (UTC)
    double silent_min = 0;                    // minutes since then
    bool rig_ok = true;
    std::string why_stale;                    // empty when fresh
};

struct FarmObservation {
    std::string scan_id, at;
    double x_mm = 0, y_mm = 0, diameter_mm = 0, height_mm = 0;
};

class FarmDb {
public:
    // Connects with a libpq connection string (empty: the PG* environment)
    // and migrates. Throws FarmDbError with libpq's message.
    static FarmDb open(const std::string& conninfo);
    FarmDb(FarmDb&&) noexcept;
    FarmDb& operator=(FarmDb&&) noexcept;
    ~FarmDb();

    int schema_version() const;

    // Each returns false for a message already stored (nothing changes).
    bool ingest(const FarmScan& s);
    bool ingest(const FarmEvent& e);
    bool ingest(const FarmStatus& s);
    bool ingest(const FarmHarvest& h);
    // An offline will carries no id: it moves the room's state only.
    void room_offline(const std::string& room);

    // Groups the ingests that follow into one transaction, for throughput.
    void begin();
    void commit();

    // `now_utc`: the time the forecast is for (empty: the database's now()).
    std::vector<PlanRow> harvest_plan(const std::string& now_utc = "") const;
    std::vector<RoomRow> rooms(double stale_after_min) const;
    std::vector<FarmObservation> history(const std::string& room, int mushroom_id) const;
    long message_count() const;

    struct Conn; // libpq's connection, in farm_db.cpp

private:
    FarmDb() = default;
    std::unique_ptr<Conn> m_conn;
    bool m_in_batch = false;
};

} // namespace capwatch::storage
