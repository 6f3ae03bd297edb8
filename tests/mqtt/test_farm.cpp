// The farm view on a real PostgreSQL (the ctest entry runs this binary
// inside pg_virtualenv, which makes a throwaway cluster and sets PG*), fed
// through a real Mosquitto broker.
#include "capwatch/daemon/farm/ingest.h"
#include "capwatch/daemon/mqtt/publisher.h"
#include "capwatch/storage/farm_db.h"

#include "mqtt_broker.h"
#include "room_scans.h"
#include "temp_dir.h"

#include <catch2/catch.hpp>
#include <nlohmann/json.hpp>
#include <libpq-fe.h>

#include <cstdio>
#include <thread>

using namespace capwatch;
using nlohmann::json;
using testing::wait_for;

namespace {

// Each test starts from an empty farm database.
void reset_farm() {
    PGconn* c = PQconnectdb("");
    REQUIRE(PQstatus(c) == CONNECTION_OK);
    PQclear(PQexec(c, "SET client_min_messages = warning; DROP SCHEMA public CASCADE; CREATE SCHEMA public;"));
    PQfinish(c);
}

struct Room {
    std::vector<storage::OutboxMessage> messages; // every message, in order
    json last_scan;
};

Room room_messages(const std::string& room, int scans, int caps, bool picking) {
    testing::TempDir dir("farm-room");
    storage::GrowthDb db = storage::GrowthDb::open(dir / "growth.db");
    const app::MqttConfig mqtt = testing::room_mqtt(room, 1);
    Room r;
    for (int n = 1; n <= scans; ++n) {
        testing::store_room_scan(db, mqtt, n, caps, picking);
        const auto rows = db.outbox_after(0, 1 << 30);
        for (const auto& m : rows) {
            r.messages.push_back(m);
            if (m.kind == "scan")
                r.last_scan = json::parse(m.payload);
        }
        std::vector<int64_t> seqs;
        for (const auto& m : rows)
            seqs.push_back(m.seq);
        db.outbox_delete(seqs); // so each harvest list is kept, as when sent at once
    }
    return r;
}

void ingest_all(storage::FarmDb& farm, const std::vector<storage::OutboxMessage>& messages) {
    for (const auto& m : messages)
        app::farm::store_message(farm, app::farm::parse_message("capwatch", m.topic, m.payload));
}

} // namespace

TEST_CASE("farm db: ingest twice changes nothing, and the plan, rooms and history read what came", "[postgres]") {
    reset_farm();
    storage::FarmDb farm = storage::FarmDb::open("");
    CHECK(farm.schema_version() == storage::kFarmDbVersion);
    const Room a = room_messages("room-a", 5, 8, false);
    const Room b = room_messages("room-b", 30, 5, true);
    ingest_all(farm, a.messages);
    ingest_all(farm, b.messages);
    const long stored = farm.message_count();
    CHECK(stored == static_cast<long>(a.messages.size() + b.messages.size()));
    // QoS 1 delivers again after a reconnect: the same messages change nothing.
    const auto plan_before = farm.harvest_plan(a.last_scan["started_at"].get<std::string>());
    ingest_all(farm, a.messages);
    ingest_all(farm, b.messages);
    CHECK(farm.message_count() == stored);
    storage::FarmScan again;
    again.room = "room-a";
    again.msg_id = a.messages.front().msg_id;
    CHECK_FALSE(farm.ingest(again));

    // The plan at room A's last scan agrees with that scan's own caps.
    const std::string at = a.last_scan["started_at"];
    long ready = 0, in6 = 0, in12 = 0, in24 = 0;
    for (const auto& c : a.last_scan["caps"]) {
        if (c["state"] == "ready")
            ++ready;
        else if (!c["hours_to_ready"].is_null()) {
            const double h = c["hours_to_ready"];
            ready += h <= 0;
            in6 += h > 0 && h <= 6;
            in12 += h > 0 && h <= 12;
            in24 += h > 0 && h <= 24;
        }
    }
    const auto plan = farm.harvest_plan(at);
    REQUIRE(plan.size() == 2);
    CHECK(plan[0].room == "room-a");
    CHECK(plan[0].ready_now == ready);
    CHECK(plan[0].within_6h == in6);
    CHECK(plan[0].within_12h == in12);
    CHECK(plan[0].within_24h == in24);
    CHECK(ready + in24 == 8);
    CHECK(plan_before[0].ready_now == plan[0].ready_now);
    // `capwatch farm plan --json` says the same, through the CLI.
    {
        const std::string cmd = std::string(CAPWATCH_CLI) + " farm plan --json --at " + at;
        FILE* p = ::popen(cmd.c_str(), "r");
        REQUIRE(p);
        std::string out;
        char buf[4096];
        while (const size_t n = std::fread(buf, 1, sizeof buf, p))
            out.append(buf, n);
        REQUIRE(::pclose(p) == 0);
        const json cli = json::parse(out);
        REQUIRE(cli["plan"].size() == 2);
        CHECK(cli["plan"][0]["room"] == "room-a");
        CHECK(cli["plan"][0]["ready_now"] == ready);
        CHECK(cli["plan"][0]["within_24h"] == in24);
    }
    // A day later every growing cap of room A is forecast ready.
    const auto later = farm.harvest_plan("2099-01-01T00:00:00Z");
    CHECK(later[0].ready_now == 8);
    // Room B's caps were all picked: nothing on its bed.
    CHECK(plan[1].room == "room-b");
    CHECK(plan[1].ready_now + plan[1].within_24h == 0);

    // One cap's history across the farm: every scan that saw it.
    const auto h = farm.history("room-b", 3);
    CHECK(h.size() == 12); // seen in scans 1-12, picked at 13
    CHECK(h.front().scan_id == "000001");
    CHECK(h.back().diameter_mm == Approx(20 + 2.0 * 12 + 3).margin(0.05));
    CHECK(farm.history("room-b", 99).empty());

    // Rooms: an offline one and a failed last scan need attention.
    auto rooms = farm.rooms(30);
    REQUIRE(rooms.size() == 2);
    CHECK(rooms[0].why_stale.empty());
    CHECK(rooms[1].last_scan_id == "000030");
    farm.room_offline("room-a");
    storage::FarmScan failed;
    failed.room = "room-b";
    failed.msg_id = "room-b/000031/1";
    failed.scan_id = "000031";
    failed.started_at = "2030-01-01T00:00:00Z";
    failed.status = "failed";
    failed.reason = "camera lost";
    CHECK(farm.ingest(failed));
    rooms = farm.rooms(30);
    CHECK(rooms[0].why_stale == "offline");
    CHECK(rooms[1].why_stale == "last scan failed");
    CHECK(farm.rooms(0.0)[1].why_stale.starts_with("silent for"));
}

TEST_CASE("farm db: a database from a newer capwatch is refused, by name", "[postgres]") {
    reset_farm();
    { storage::FarmDb::open(""); }
    PGconn* c = PQconnectdb("");
    PQclear(PQexec(c, "UPDATE farm_meta SET value = '99' WHERE key = 'version'"));
    PQfinish(c);
    CHECK_THROWS_WITH(storage::FarmDb::open(""), Catch::Matchers::Contains("schema version 99"));
    CHECK_THROWS_WITH(storage::FarmDb::open("host=127.0.0.1 port=1 connect_timeout=2"),
                      Catch::Matchers::Contains("cannot connect"));
}

TEST_CASE("farm ingest: rooms publish through a real broker into PostgreSQL, through an ingester restart",
          "[postgres][broker]") {
    reset_farm();
    testing::MosquittoBroker broker;
    testing::TempDir dir("farm-ingest");
    app::farm::IngestOptions in;
    in.broker.port = broker.port();
    in.broker.keepalive_s = 5;
    in.broker.client_id = "farm-test";
    std::atomic<bool> stop{false};
    app::farm::IngestStats first;
    std::thread ingester([&] { first = app::farm::run_ingest(in, stop); });
    const bool migrated = wait_for(
        [&] {
            try {
                return storage::FarmDb::open("").schema_version() == storage::kFarmDbVersion;
            } catch (const storage::FarmDbError&) {
                return false;
            }
        },
        20);
    if (!migrated) {
        stop = true;
        ingester.join();
    }
    REQUIRE(migrated);
    std::this_thread::sleep_for(std::chrono::milliseconds(500)); // subscribed

    std::vector<std::unique_ptr<storage::GrowthDb>> dbs;
    std::vector<std::unique_ptr<app::mqtt::OutboxPublisher>> pubs;
    const std::vector<std::string> names = {"east-1", "east-2", "west-1"};
    for (const auto& name : names) {
        std::filesystem::create_directories(dir / name);
        dbs.push_back(std::make_unique<storage::GrowthDb>(storage::GrowthDb::open(dir / name / "growth.db")));
        pubs.push_back(std::make_unique<app::mqtt::OutboxPublisher>(testing::room_mqtt(name, broker.port()),
                                                                     dir / name / "growth.db", "test"));
    }
    const auto publish_scans = [&](int from, int to) {
        for (int n = from; n <= to; ++n)
            for (size_t r = 0; r < names.size(); ++r) {
                testing::store_room_scan(*dbs[r], testing::room_mqtt(names[r], broker.port()), n, 6, true);
                pubs[r]->wake();
            }
    };
    publish_scans(1, 10);
    const auto all_sent = [&] {
        for (const auto& db : dbs)
            if (db->outbox_stats().pending > 0)
                return false;
        return true;
    };
    REQUIRE(wait_for(all_sent, 30));
    // The ingester goes away; the broker keeps its session's messages.
    std::this_thread::sleep_for(std::chrono::milliseconds(500));
    stop = true;
    ingester.join();
    CHECK(first.stored > 0);
    publish_scans(11, 25);
    REQUIRE(wait_for(all_sent, 30));
    stop = false;
    in.idle_exit_s = 3;
    const app::farm::IngestStats second = app::farm::run_ingest(in, stop);
    CHECK(second.stored > 0);
    CHECK(second.rejected == 0);

    storage::FarmDb farm = storage::FarmDb::open("");
    long sent = 0;
    for (const auto& db : dbs)
        sent += static_cast<long>(db->outbox_stats().sent);
    // Everything the rooms had acknowledged is in PostgreSQL, once; status
    // messages come on top.
    CHECK(first.stored + second.stored >= sent);
    const auto rooms = farm.rooms(1e6);
    REQUIRE(rooms.size() == 3);
    for (const auto& r : rooms)
        CHECK(r.last_scan_id == "000025");
    CHECK(farm.history("west-1", 6).size() == 15); // seen in scans 1-15, picked at 16
}
