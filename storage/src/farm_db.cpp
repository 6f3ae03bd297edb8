#include "capwatch/storage/farm_db.h"

#include <libpq-fe.h>

#include <cstdio>
#include <cstdlib>
#include <iterator>

namespace capwatch::storage {

namespace {

// The schema, one step per version: steps[v] takes version v to v + 1.
const char* const kFarmMigrations[] = {
    R"sql(
    CREATE TABLE messages (
      room        text NOT NULL,
      msg_id      text NOT NULL,
      type        text NOT NULL,
      received_at timestamptz NOT NULL DEFAULT now(),
      PRIMARY KEY (room, msg_id)
    );
    CREATE TABLE rooms (
      room             text PRIMARY KEY,
      state            text NOT NULL DEFAULT 'online',
      status_at        timestamptz,
      last_scan_id     text,
      last_scan_at     timestamptz,
      last_scan_status text,
      next_scan_at     timestamptz,
      caps_on_bed      integer,
      ready_now        integer,
      rig_ok           boolean NOT NULL DEFAULT true,
      rig_problem      text NOT NULL DEFAULT '',
      last_heard       timestamptz NOT NULL DEFAULT now()
    );
    CREATE TABLE scans (
      room        text NOT NULL,
      scan_id     text NOT NULL,
      started_at  timestamptz NOT NULL,
      status      text NOT NULL,
      reason      text NOT NULL,
      frames      integer NOT NULL,
      caps        integer NOT NULL,
      PRIMARY KEY (room, scan_id)
    );
    CREATE TABLE mushrooms (
      room             text NOT NULL,
      id               integer NOT NULL,
      state            text NOT NULL,
      x_mm             real NOT NULL,
      y_mm             real NOT NULL,
      diameter_mm      real NOT NULL,
      height_mm        real NOT NULL,
      growth_mm_per_h  real NOT NULL DEFAULT 0,
      hours_to_ready   real,
      as_of            timestamptz NOT NULL,
      PRIMARY KEY (room, id)
    );
    -- The plan reads only the caps still on the beds, however many a year harvested.
    CREATE INDEX mushrooms_on_bed ON mushrooms (room) WHERE state IN ('growing', 'ready');
    CREATE TABLE observations (
      room        text NOT NULL,
      id          integer NOT NULL,
      at          timestamptz NOT NULL,
      scan_id     text NOT NULL,
      x_mm        real NOT NULL,
      y_mm        real NOT NULL,
      diameter_mm real NOT NULL,
      height_mm   real NOT NULL,
      PRIMARY KEY (room, id, at)
    );
    CREATE TABLE events (
      room        text NOT NULL,
      msg_id      text NOT NULL,
      scan_id     text NOT NULL,
      at          timestamptz NOT NULL,
      kind        text NOT NULL,
      mushroom_id integer NOT NULL,
      PRIMARY KEY (room, msg_id)
    );
    CREATE INDEX events_by_mushroom ON events (room, mushroom_id);
    CREATE TABLE harvest_lists (
      room      text PRIMARY KEY,
      scan_id   text NOT NULL,
      at        timestamptz NOT NULL,
      ready_ids integer[] NOT NULL
    );
    )sql",
};
static_assert(std::size(kFarmMigrations) == kFarmDbVersion);

struct ResultDeleter {
    void operator()(PGresult* r) const { PQclear(r); }
};
using Result = std::unique_ptr<PGresult, ResultDeleter>;

// A parameter in text format; nullopt is SQL NULL.
using Param = std::optional<std::string>;

std::string num(double v) {
    char b[40];
    std::snprintf(b, sizeof b, "%.6g", v);
    return b;
}

// A PostgreSQL array literal of numbers ("{1,2.5,NULL}").
template <class T, class F>
std::string array_of(const std::vector<T>& items, F&& field) {
    std::string s = "{";
    for (size_t i = 0; i < items.size(); ++i) {
        if (i)
            s += ',';
        s += field(items[i]);
    }
    return s + "}";
}

} // namespace

struct FarmDb::Conn {
    struct Deleter {
        void operator()(PGconn* c) const { PQfinish(c); }
    };
    std::unique_ptr<PGconn, Deleter> pg;

    Result run(const char* sql, const std::vector<Param>& params = {}) const {
        std::vector<const char*> values;
        for (const Param& p : params)
            values.push_back(p ? p->c_str() : nullptr);
        Result r(PQexecParams(pg.get(), sql, static_cast<int>(values.size()), nullptr, values.data(), nullptr,
                              nullptr, 0));
        const ExecStatusType st = r ? PQresultStatus(r.get()) : PGRES_FATAL_ERROR;
        if (st != PGRES_COMMAND_OK && st != PGRES_TUPLES_OK)
            throw FarmDbError(std::string("farm database: ") + PQerrorMessage(pg.get()));
        return r;
    }
    void exec(const char* sql) const {
        Result r(PQexec(pg.get(), sql));
        const ExecStatusType st = r ? PQresultStatus(r.get()) : PGRES_FATAL_ERROR;
        if (st != PGRES_COMMAND_OK && st != PGRES_TUPLES_OK)
            throw FarmDbError(std::string("farm database: ") + PQerrorMessage(pg.get()));
    }
};

namespace {

std::string text(const Result& r, int row, int col) {
    return PQgetisnull(r.get(), row, col) ? std::string() : PQgetvalue(r.get(), row, col);
}
long integer(const Result& r, int row, int col) { return std::atol(PQgetvalue(r.get(), row, col)); }
double real(const Result& r, int row, int col) { return std::atof(PQgetvalue(r.get(), row, col)); }

Param opt_text(const std::string& s) { return s.empty() ? Param() : Param(s); }

} // namespace

FarmDb::FarmDb(FarmDb&&) noexcept = default;
FarmDb& FarmDb::operator=(FarmDb&&) noexcept = default;
FarmDb::~FarmDb() = default;

FarmDb FarmDb::open(const std::string& conninfo) {
    FarmDb f;
    f.m_conn = std::make_unique<Conn>();
    f.m_conn->pg.reset(PQconnectdb(conninfo.c_str()));
    if (!f.m_conn->pg || PQstatus(f.m_conn->pg.get()) != CONNECTION_OK)
        throw FarmDbError("farm database: cannot connect (" +
                          std::string(f.m_conn->pg ? PQerrorMessage(f.m_conn->pg.get()) : "out of memory") + ")");
    f.m_conn->exec("SET client_min_messages = warning");
    f.m_conn->exec("SET TIME ZONE 'UTC'");
    // One migrator at a time, whoever else opens the database (two
    // ingesters starting together would race even CREATE ... IF NOT EXISTS).
    f.m_conn->exec("BEGIN");
    try {
        f.m_conn->exec("SELECT pg_advisory_xact_lock(6473622)"); // 'cwf' in ASCII: capwatch farm
        f.m_conn->exec("CREATE TABLE IF NOT EXISTS farm_meta (key text PRIMARY KEY, value text NOT NULL)");
        int version = 0;
        {
            Result r = f.m_conn->run("SELECT value FROM farm_meta WHERE key = 'version'");
            if (PQntuples(r.get()) == 1)
                version = static_cast<int>(integer(r, 0, 0));
        }
        if (version > kFarmDbVersion)
            throw FarmDbError("farm database: schema version " + std::to_string(version) +
                              " is newer than this capwatch knows (" + std::to_string(kFarmDbVersion) + ")");
        for (int v = version; v < kFarmDbVersion; ++v) {
            f.m_conn->exec(kFarmMigrations[v]);
            f.m_conn->run("INSERT INTO farm_meta (key, value) VALUES ('version', $1) "
                          "ON CONFLICT (key) DO UPDATE SET value = excluded.value",
                          {std::to_string(v + 1)});
        }
        f.m_conn->exec("COMMIT");
    } catch (...) {
        PQclear(PQexec(f.m_conn->pg.get(), "ROLLBACK"));
        throw;
    }
    return f;
}

int FarmDb::schema_version() const {
    Result r = m_conn->run("SELECT value FROM farm_meta WHERE key = 'version'");
    return PQntuples(r.get()) == 1 ? static_cast<int>(integer(r, 0, 0)) : 0;
}

void FarmDb::begin() {
    m_conn->exec("BEGIN");
    m_in_batch = true;
}

void FarmDb::commit() {
    m_in_batch = false;
    m_conn->exec("COMMIT");
}

namespace {

// One message's writes: in the caller's batch, or a transaction of its own.
template <class F>
bool in_transaction(const FarmDb::Conn& c, bool in_batch, F&& body) {
    if (in_batch)
        return body();
    c.exec("BEGIN");
    try {
        const bool fresh = body();
        c.exec("COMMIT");
        return fresh;
    } catch (...) {
        PQclear(PQexec(c.pg.get(), "ROLLBACK"));
        throw;
    }
}

// Records the message id; false when it was there already.
bool first_time(const FarmDb::Conn& c, const std::string& room, const std::string& msg_id, const char* type) {
    Result r = c.run("INSERT INTO messages (room, msg_id, type) VALUES ($1, $2, $3) ON CONFLICT DO NOTHING",
                     {room, msg_id, std::string(type)});
    if (std::atoi(PQcmdTuples(r.get())) == 0)
        return false;
    c.run("INSERT INTO rooms (room) VALUES ($1) ON CONFLICT (room) DO UPDATE SET last_heard = now()", {room});
    return true;
}

void upsert_caps(const FarmDb::Conn& c, const std::string& room, const std::string& at,
                 const std::vector<FarmCap>& caps) {
    if (caps.empty())
        return;
    const auto id = [](const FarmCap& k) { return std::to_string(k.id); };
    c.run(R"sql(
      INSERT INTO mushrooms (room, id, state, x_mm, y_mm, diameter_mm, height_mm, growth_mm_per_h, hours_to_ready, as_of)
      SELECT $1, u.id, u.state, u.x, u.y, u.d, u.h, u.g, u.t, $2::timestamptz
      FROM unnest($3::int[], $4::text[], $5::real[], $6::real[], $7::real[], $8::real[], $9::real[], $10::real[])
           AS u(id, state, x, y, d, h, g, t)
      ON CONFLICT (room, id) DO UPDATE SET
        state = excluded.state, x_mm = excluded.x_mm, y_mm = excluded.y_mm, diameter_mm = excluded.diameter_mm,
        height_mm = excluded.height_mm, growth_mm_per_h = excluded.growth_mm_per_h,
        hours_to_ready = excluded.hours_to_ready, as_of = excluded.as_of
      WHERE mushrooms.as_of <= excluded.as_of
    )sql",
          {room, at, array_of(caps, id), array_of(caps, [](const FarmCap& k) { return "\"" + k.state + "\""; }),
           array_of(caps, [](const FarmCap& k) { return num(k.x_mm); }),
           array_of(caps, [](const FarmCap& k) { return num(k.y_mm); }),
           array_of(caps, [](const FarmCap& k) { return num(k.diameter_mm); }),
           array_of(caps, [](const FarmCap& k) { return num(k.height_mm); }),
           array_of(caps, [](const FarmCap& k) { return num(k.growth_mm_per_h); }),
           array_of(caps, [](const FarmCap& k) { return k.hours_to_ready ? num(*k.hours_to_ready) : "NULL"; })});
}

} // namespace

bool FarmDb::ingest(const FarmScan& s) {
    return in_transaction(*m_conn, m_in_batch, [&] {
        if (!first_time(*m_conn, s.room, s.msg_id, "scan"))
            return false;
        m_conn->run("INSERT INTO scans (room, scan_id, started_at, status, reason, frames, caps) "
                    "VALUES ($1, $2, $3, $4, $5, $6, $7) ON CONFLICT DO NOTHING",
                    {s.room, s.scan_id, s.started_at, s.status, s.reason, std::to_string(s.frames),
                     std::to_string(s.caps.size())});
        m_conn->run("UPDATE rooms SET last_scan_id = $2, last_scan_at = $3, last_scan_status = $4 "
                    "WHERE room = $1 AND (last_scan_at IS NULL OR last_scan_at <= $3::timestamptz)",
                    {s.room, s.scan_id, s.started_at, s.status});
        upsert_caps(*m_conn, s.room, s.started_at, s.caps);
        std::vector<FarmCap> seen;
        for (const FarmCap& k : s.caps)
            if (k.seen)
                seen.push_back(k);
        if (!seen.empty())
            m_conn->run(R"sql(
              INSERT INTO observations (room, id, at, scan_id, x_mm, y_mm, diameter_mm, height_mm)
              SELECT $1, u.id, $2::timestamptz, $3, u.x, u.y, u.d, u.h
              FROM unnest($4::int[], $5::real[], $6::real[], $7::real[], $8::real[]) AS u(id, x, y, d, h)
              ON CONFLICT DO NOTHING
            )sql",
                        {s.room, s.started_at, s.scan_id,
                         array_of(seen, [](const FarmCap& k) { return std::to_string(k.id); }),
                         array_of(seen, [](const FarmCap& k) { return num(k.x_mm); }),
                         array_of(seen, [](const FarmCap& k) { return num(k.y_mm); }),
                         array_of(seen, [](const FarmCap& k) { return num(k.diameter_mm); }),
                         array_of(seen, [](const FarmCap& k) { return num(k.height_mm); })});
        return true;
    });
}

bool FarmDb::ingest(const FarmEvent& e) {
    return in_transaction(*m_conn, m_in_batch, [&] {
        if (!first_time(*m_conn, e.room, e.msg_id, "event"))
            return false;
        m_conn->run("INSERT INTO events (room, msg_id, scan_id, at, kind, mushroom_id) VALUES ($1, $2, $3, $4, $5, $6)",
                    {e.room, e.msg_id, e.scan_id, e.at, e.kind, std::to_string(e.mushroom_id)});
        // Harvested and lost take the cap off the bed; the others carry its
        // latest measurements. Either only moves the cap's state forward.
        if (e.mushroom) {
            FarmCap k = *e.mushroom;
            if (e.kind == "harvested" || e.kind == "lost")
                k.state = e.kind;
            upsert_caps(*m_conn, e.room, e.at, {k});
        } else if (e.kind == "harvested" || e.kind == "lost") {
            m_conn->run("UPDATE mushrooms SET state = $3, as_of = $4 WHERE room = $1 AND id = $2 AND as_of <= $4::timestamptz",
                        {e.room, std::to_string(e.mushroom_id), e.kind, e.at});
        }
        return true;
    });
}

bool FarmDb::ingest(const FarmStatus& s) {
    return in_transaction(*m_conn, m_in_batch, [&] {
        if (!first_time(*m_conn, s.room, s.msg_id, "status"))
            return false;
        m_conn->run("UPDATE rooms SET state = $2, status_at = $3, next_scan_at = $4, caps_on_bed = $5, ready_now = $6, "
                    "rig_ok = $7, rig_problem = $8 WHERE room = $1 AND (status_at IS NULL OR status_at <= $3::timestamptz)",
                    {s.room, s.state, s.at, opt_text(s.next_scan_at), std::to_string(s.caps_on_bed),
                     std::to_string(s.ready_now), std::string(s.rig_ok ? "true" : "false"), s.rig_problem});
        if (!s.last_scan_id.empty())
            m_conn->run("UPDATE rooms SET last_scan_id = $2, last_scan_at = $3, last_scan_status = $4 "
                        "WHERE room = $1 AND (last_scan_at IS NULL OR last_scan_at <= $3::timestamptz)",
                        {s.room, s.last_scan_id, s.last_scan_at, s.last_scan_status});
        return true;
    });
}

bool FarmDb::ingest(const FarmHarvest& h) {
    return in_transaction(*m_conn, m_in_batch, [&] {
        if (!first_time(*m_conn, h.room, h.msg_id, "harvest"))
            return false;
        m_conn->run("INSERT INTO harvest_lists (room, scan_id, at, ready_ids) VALUES ($1, $2, $3, $4) "
                    "ON CONFLICT (room) DO UPDATE SET scan_id = excluded.scan_id, at = excluded.at, "
                    "ready_ids = excluded.ready_ids WHERE harvest_lists.at <= excluded.at",
                    {h.room, h.scan_id, h.at, array_of(h.ready_ids, [](int id) { return std::to_string(id); })});
        return true;
    });
}

void FarmDb::room_offline(const std::string& room) {
    m_conn->run("INSERT INTO rooms (room, state) VALUES ($1, 'offline') "
                "ON CONFLICT (room) DO UPDATE SET state = 'offline', last_heard = now()",
                {room});
}

std::vector<PlanRow> FarmDb::harvest_plan(const std::string& now_utc) const {
    // A cap forecast ready h hours after its scan is ready h minus the hours
    // since then from now.
    Result r = m_conn->run(R"sql(
      WITH now AS (SELECT coalesce($1::timestamptz, now()) AS t),
      caps AS (
        SELECT room, state, hours_to_ready - extract(epoch FROM ((SELECT t FROM now) - as_of)) / 3600.0 AS left_h
        FROM mushrooms WHERE state IN ('growing', 'ready')
      )
      SELECT r.room,
             count(*) FILTER (WHERE c.state = 'ready' OR c.left_h <= 0),
             count(*) FILTER (WHERE c.state = 'growing' AND c.left_h > 0 AND c.left_h <= 6),
             count(*) FILTER (WHERE c.state = 'growing' AND c.left_h > 0 AND c.left_h <= 12),
             count(*) FILTER (WHERE c.state = 'growing' AND c.left_h > 0 AND c.left_h <= 24)
      FROM rooms r LEFT JOIN caps c ON c.room = r.room  -- a room with an empty bed says 0
      GROUP BY r.room ORDER BY r.room
    )sql",
                           {opt_text(now_utc)});
    std::vector<PlanRow> out;
    for (int i = 0; i < PQntuples(r.get()); ++i)
        out.push_back({text(r, i, 0), integer(r, i, 1), integer(r, i, 2), integer(r, i, 3), integer(r, i, 4)});
    return out;
}

std::vector<RoomRow> FarmDb::rooms(double stale_after_min) const {
    Result r = m_conn->run(R"sql(
      SELECT room, state, coalesce(last_scan_id, ''), coalesce(last_scan_status, ''),
             coalesce(to_char(last_scan_at, 'YYYY-MM-DD"T"HH24:MI:SS"Z"'), ''),
             coalesce(to_char(next_scan_at, 'YYYY-MM-DD"T"HH24:MI:SS"Z"'), ''), rig_problem,
             to_char(last_heard, 'YYYY-MM-DD"T"HH24:MI:SS"Z"'),
             extract(epoch FROM (now() - last_heard)) / 60.0, rig_ok
      FROM rooms ORDER BY room
    )sql");
    std::vector<RoomRow> out;
    for (int i = 0; i < PQntuples(r.get()); ++i) {
        RoomRow row;
        row.room = text(r, i, 0);
        row.state = text(r, i, 1);
        row.last_scan_id = text(r, i, 2);
        row.last_scan_status = text(r, i, 3);
        row.last_scan_at = text(r, i, 4);
        row.next_scan_at = text(r, i, 5);
        row.rig_problem = text(r, i, 6);
        row.last_heard = text(r, i, 7);
        row.silent_min = real(r, i, 8);
        row.rig_ok = text(r, i, 9) == "t";
        if (row.state == "offline")
            row.why_stale = "offline";
        else if (row.silent_min > stale_after_min)
            row.why_stale = "silent for " + std::to_string(static_cast<long>(row.silent_min)) + " min";
        else if (row.last_scan_status == "failed")
            row.why_stale = "last scan failed";
        else if (!row.rig_ok)
            row.why_stale = "rig: " + row.rig_problem;
        out.push_back(std::move(row));
    }
    return out;
}

std::vector<FarmObservation> FarmDb::history(const std::string& room, int mushroom_id) const {
    Result r = m_conn->run("SELECT scan_id, to_char(at, 'YYYY-MM-DD\"T\"HH24:MI:SS\"Z\"'), x_mm, y_mm, diameter_mm, "
                           "height_mm FROM observations WHERE room = $1 AND id = $2 ORDER BY at",
                           {room, std::to_string(mushroom_id)});
    std::vector<FarmObservation> out;
    for (int i = 0; i < PQntuples(r.get()); ++i)
        out.push_back({text(r, i, 0), text(r, i, 1), real(r, i, 2), real(r, i, 3), real(r, i, 4), real(r, i, 5)});
    return out;
}

long FarmDb::message_count() const {
    Result r = m_conn->run("SELECT count(*) FROM messages");
    return integer(r, 0, 0);
}

} // namespace capwatch::storage
