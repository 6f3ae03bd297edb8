// The MQTT outbox in the growth database: written in a scan's transaction,
// bounded by a byte budget that spares events, emptied on PUBACK.
#include "capwatch/storage/capture_set.h"
#include "capwatch/storage/growth_db.h"

#include "temp_dir.h"

#include <catch2/catch.hpp>

#include <set>

using namespace capwatch::storage;
using capwatch::testing::TempDir;

namespace {

ScanRecord scan(int k) {
    ScanRecord s;
    s.scan_id = scan_id_of(k);
    s.started_at = "2025-03-18T08:00:" + std::string(k < 10 ? "0" : "") + std::to_string(k) + "Z";
    s.finished_at = s.started_at;
    s.started_s = 1742284800.0 + k;
    s.frames = 17;
    s.timing_json = "{}";
    s.pipeline_version = "test";
    s.config_hash = "abc";
    return s;
}

OutboxMessage msg(int k, int seq, const std::string& kind, size_t bytes) {
    OutboxMessage m;
    m.msg_id = "r1/" + scan_id_of(k) + "/" + std::to_string(seq);
    m.kind = kind;
    m.topic = "capwatch/r1/" + kind;
    m.payload = std::string(bytes, 'x');
    m.retain = kind == "harvest";
    return m;
}

// A scan with its summary (300 bytes), harvest list (100) and one event (100).
void store(GrowthDb& db, int k) {
    db.store_scan(scan(k), {}, {}, {}, [k] {
        return std::vector<OutboxMessage>{msg(k, 1, "scan", 300), msg(k, 2, "harvest", 100), msg(k, 3, "event", 100)};
    });
}

} // namespace

TEST_CASE("outbox: a scan's messages commit with the scan, or not at all", "[storage]") {
    TempDir dir("outbox");
    GrowthDb db = GrowthDb::open(dir / "growth.db");
    REQUIRE(db.schema_version() == kGrowthDbVersion);
    store(db, 1);
    const auto rows = db.outbox_after(0, 100);
    REQUIRE(rows.size() == 3);
    CHECK(rows[0].msg_id == "r1/000001/1");
    CHECK(rows[1].kind == "harvest");
    CHECK(rows[1].retain);
    CHECK(rows[2].seq > rows[1].seq);
    CHECK(rows[0].payload == std::string(300, 'x'));

    // The same scan again fails on its scan id: none of its messages stay.
    CHECK_THROWS_AS(store(db, 1), DbError);
    CHECK(db.outbox_stats().pending == 3);
    // A builder that fails takes the scan down with it.
    CHECK_THROWS(db.store_scan(scan(2), {}, {}, {}, []() -> std::vector<OutboxMessage> {
        throw std::runtime_error("payload failed");
    }));
    CHECK_FALSE(db.has_scan(scan_id_of(2)));
    CHECK(db.outbox_stats().pending == 3);
}

TEST_CASE("outbox: past its byte budget the oldest scan summaries go first, never an event", "[storage]") {
    TempDir dir("outbox");
    GrowthDb db = GrowthDb::open(dir / "growth.db");
    db.set_outbox_budget(2000);
    for (int k = 1; k <= 10; ++k)
        store(db, k);
    const auto rows = db.outbox_after(0, 1000);
    std::set<int> events, summaries, harvests; // by scan number
    long long bytes = 0;
    for (const auto& m : rows) {
        bytes += static_cast<long long>(m.payload.size());
        const int k = std::stoi(m.msg_id.substr(3, 6));
        (m.kind == "event" ? events : m.kind == "scan" ? summaries : harvests).insert(k);
    }
    // Every event is kept; so are the newest summary and the newest harvest list.
    CHECK(events.size() == 10);
    CHECK(summaries.count(10) == 1);
    CHECK(harvests == std::set<int>{10});
    CHECK(bytes <= 2000);
    // The summaries kept are the newest ones, and every missing one is counted.
    CHECK(*summaries.begin() > 1);
    for (int k = *summaries.begin(); k <= 10; ++k)
        CHECK(summaries.count(k) == 1);
    const OutboxStats st = db.outbox_stats();
    CHECK(st.dropped_scans == static_cast<long long>(10 - summaries.size()));
    CHECK(st.superseded == 9); // each newer harvest list replaced the unsent one before
    CHECK(st.pending_bytes == bytes);
}

TEST_CASE("outbox: PUBACKed messages are deleted and counted, and sequence numbers are never reused", "[storage]") {
    TempDir dir("outbox");
    int64_t last = 0;
    {
        GrowthDb db = GrowthDb::open(dir / "growth.db");
        store(db, 1);
        std::vector<int64_t> seqs;
        for (const auto& m : db.outbox_after(0, 100)) {
            seqs.push_back(m.seq);
            last = m.seq;
        }
        db.outbox_delete(seqs);
        db.outbox_delete(seqs); // a PUBACK seen twice counts once
        CHECK(db.outbox_stats().pending == 0);
        CHECK(db.outbox_stats().sent == 3);
    }
    // Reopened, as after a restart: new messages come after every old one.
    GrowthDb db = GrowthDb::open(dir / "growth.db");
    store(db, 2);
    const auto rows = db.outbox_after(0, 100);
    REQUIRE(rows.size() == 3);
    CHECK(rows.front().seq > last);
    CHECK(db.outbox_after(rows[0].seq, 1).front().seq == rows[1].seq);
}
