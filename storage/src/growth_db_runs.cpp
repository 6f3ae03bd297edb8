// The growth database's gaps and daemon runs (growth_db.h, GapRow, RunStart).
#include "capwatch/storage/growth_db.h"

#include "capwatch/storage/crash_point.h"
#include "sqlite_statement.h"

#include <algorithm>

namespace capwatch::storage {

namespace {

void insert_gap(sqlite3* db, const std::filesystem::path& file, const GapRow& g) {
    Statement s(db, "INSERT INTO gaps (slot_at, slot_s, reason, ended_at, ended_s) VALUES (?, ?, ?, ?, ?)", file);
    s.bind(1, g.slot_at).bind(2, g.slot_s).bind(3, g.reason);
    if (g.ended_at.empty())
        s.bind_null(4).bind_null(5);
    else
        s.bind(4, g.ended_at).bind(5, g.ended_s);
    s.run();
}

} // namespace

void GrowthDb::record_gap(const std::string& slot_at, double slot_s, const std::string& reason) {
    record_gap(GapRow{slot_at, reason, slot_s, "", slot_s});
}

void GrowthDb::record_gap(const GapRow& gap) { insert_gap(m_handle->db, m_file, gap); }

std::vector<GapRow> GrowthDb::gaps(int last) const {
    Statement s(m_handle->db,
                "SELECT * FROM (SELECT slot_at, reason, slot_s, ended_at, ended_s, id FROM gaps "
                "ORDER BY id DESC LIMIT ?) ORDER BY 6",
                m_file);
    s.bind(1, last > 0 ? static_cast<int64_t>(last) : int64_t(-1));
    std::vector<GapRow> out;
    while (s.step()) {
        GapRow g{s.text(0), s.text(1), s.real(2), s.text(3), s.real(2)};
        if (!s.is_null(4))
            g.ended_s = s.real(4);
        out.push_back(std::move(g));
    }
    return out;
}

RunStart GrowthDb::begin_run(const Instant& at, const std::string& version) {
    sqlite3* db = m_handle->db;
    RunStart start;
    exec("BEGIN IMMEDIATE");
    try {
        Statement prev(db,
                       "SELECT alive_at, alive_s, stopped_at, stopped_s FROM runs ORDER BY id DESC LIMIT 1", m_file);
        if (prev.step()) {
            start.previous_stopped_cleanly = !prev.is_null(2);
            const Instant last = start.previous_stopped_cleanly ? Instant{prev.real(3), prev.text(2)}
                                                                : Instant{prev.real(1), prev.text(0)};
            GapRow g;
            g.slot_at = last.at;
            g.slot_s = last.s;
            g.reason = start.previous_stopped_cleanly
                           ? "daemon not running (stopped cleanly)"
                           : "daemon not running (no clean stop: killed, crashed or power lost)";
            const bool clock_behind = at.s < last.s;
            g.ended_at = clock_behind ? last.at : at.at;
            g.ended_s = std::max(at.s, last.s);
            insert_gap(db, m_file, g);
            start.downtime = g;
        }
        Statement add(db,
                      "INSERT INTO runs (started_at, started_s, alive_at, alive_s, version) VALUES (?, ?, ?, ?, ?)",
                      m_file);
        add.bind(1, at.at).bind(2, at.s).bind(3, at.at).bind(4, at.s).bind(5, version);
        add.run();
        start.run_id = sqlite3_last_insert_rowid(db);
        crash_point("run.begin");
        exec("COMMIT");
    } catch (...) {
        sqlite3_exec(db, "ROLLBACK", nullptr, nullptr, nullptr);
        throw;
    }
    return start;
}

void GrowthDb::mark_alive(int64_t run_id, const Instant& at) {
    // Never backwards: a clock that jumped back leaves the mark where it was.
    Statement s(m_handle->db, "UPDATE runs SET alive_at = ?, alive_s = ? WHERE id = ? AND alive_s <= ?", m_file);
    s.bind(1, at.at).bind(2, at.s).bind(3, run_id).bind(4, at.s);
    s.run();
}

void GrowthDb::end_run(int64_t run_id, const Instant& at) {
    Statement s(m_handle->db,
                "UPDATE runs SET stopped_at = CASE WHEN alive_s <= ?1 THEN ?2 ELSE alive_at END, "
                "stopped_s = max(alive_s, ?1) WHERE id = ?3",
                m_file);
    s.bind(1, at.s).bind(2, at.at).bind(3, run_id);
    s.run();
}

} // namespace capwatch::storage
