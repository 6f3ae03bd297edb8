// The growth database's MQTT outbox (growth_db.h, OutboxMessage).
#include "capwatch/storage/growth_db.h"

#include "sqlite_statement.h"

namespace capwatch::storage {

namespace {

void bump(sqlite3* db, const std::filesystem::path& file, const char* counter, int64_t by) {
    Statement s(db, "UPDATE outbox_counters SET value = value + ? WHERE name = ?", file);
    s.bind(1, by).bind(2, std::string(counter));
    s.run();
}

} // namespace

void GrowthDb::enqueue_outbox(const std::vector<OutboxMessage>& messages) {
    sqlite3* db = m_handle->db;
    Statement add(db,
                  "INSERT INTO outbox (msg_id, kind, topic, payload, qos, retain) VALUES (?, ?, ?, ?, ?, ?)",
                  m_file);
    Statement supersede(db, "DELETE FROM outbox WHERE kind = 'harvest' AND topic = ?", m_file);
    for (const OutboxMessage& m : messages) {
        // A retained list is state, not history: the broker keeps only the
        // newest, so an unsent older one is worth nothing once a newer exists.
        if (m.kind == "harvest" && m.retain) {
            supersede.bind(1, m.topic);
            supersede.run();
            if (const int n = sqlite3_changes(db); n > 0)
                bump(db, m_file, "superseded", n);
        }
        add.bind(1, m.msg_id).bind(2, m.kind).bind(3, m.topic);
        add.bind(4, std::vector<uint8_t>(m.payload.begin(), m.payload.end()));
        add.bind(5, m.qos).bind(6, m.retain ? 1 : 0);
        add.run();
    }
    if (m_outbox_budget_bytes <= 0)
        return;
    Statement total(db, "SELECT coalesce(sum(length(payload)), 0) FROM outbox", m_file);
    total.step();
    int64_t bytes = total.integer(0);
    if (bytes <= m_outbox_budget_bytes)
        return;
    // Oldest scan summaries first; the newest scan's own summary stays, so
    // the broker always hears of the last scan.
    Statement oldest(db,
                     "SELECT seq, length(payload) FROM outbox WHERE kind = 'scan' "
                     "AND seq < (SELECT max(seq) FROM outbox WHERE kind = 'scan') ORDER BY seq",
                     m_file);
    std::vector<int64_t> drop;
    while (bytes > m_outbox_budget_bytes && oldest.step()) {
        drop.push_back(oldest.integer(0));
        bytes -= oldest.integer(1);
    }
    Statement del(db, "DELETE FROM outbox WHERE seq = ?", m_file);
    for (const int64_t seq : drop) {
        del.bind(1, seq);
        del.run();
    }
    if (!drop.empty())
        bump(db, m_file, "dropped_scans", static_cast<int64_t>(drop.size()));
}

std::vector<OutboxMessage> GrowthDb::outbox_after(int64_t after_seq, int limit) const {
    Statement s(m_handle->db,
                "SELECT seq, msg_id, kind, topic, payload, qos, retain FROM outbox WHERE seq > ? ORDER BY seq LIMIT ?",
                m_file);
    s.bind(1, after_seq).bind(2, limit);
    std::vector<OutboxMessage> out;
    while (s.step()) {
        OutboxMessage m;
        m.seq = s.integer(0);
        m.msg_id = s.text(1);
        m.kind = s.text(2);
        m.topic = s.text(3);
        const std::vector<uint8_t> payload = s.blob(4);
        m.payload.assign(payload.begin(), payload.end());
        m.qos = static_cast<int>(s.integer(5));
        m.retain = s.integer(6) != 0;
        out.push_back(std::move(m));
    }
    return out;
}

void GrowthDb::outbox_delete(const std::vector<int64_t>& seqs) {
    if (seqs.empty())
        return;
    exec("BEGIN IMMEDIATE");
    try {
        Statement del(m_handle->db, "DELETE FROM outbox WHERE seq = ?", m_file);
        int64_t gone = 0;
        for (const int64_t seq : seqs) {
            del.bind(1, seq);
            del.run();
            gone += sqlite3_changes(m_handle->db);
        }
        bump(m_handle->db, m_file, "sent", gone);
        exec("COMMIT");
    } catch (...) {
        sqlite3_exec(m_handle->db, "ROLLBACK", nullptr, nullptr, nullptr);
        throw;
    }
}

OutboxStats GrowthDb::outbox_stats() const {
    OutboxStats st;
    {
        Statement s(m_handle->db, "SELECT count(*), coalesce(sum(length(payload)), 0) FROM outbox", m_file);
        s.step();
        st.pending = static_cast<long>(s.integer(0));
        st.pending_bytes = s.integer(1);
    }
    Statement c(m_handle->db, "SELECT name, value FROM outbox_counters", m_file);
    while (c.step()) {
        const std::string name = c.text(0);
        (name == "sent" ? st.sent : name == "dropped_scans" ? st.dropped_scans : st.superseded) = c.integer(1);
    }
    return st;
}

} // namespace capwatch::storage
