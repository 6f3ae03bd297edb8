// capwatch-farm-bench: the farm at scale (make bench-farm runs it).
//
//   capwatch-farm-bench publish --broker-port P --rooms 50 --hours 6 --caps 300 --dir D
//       every room a growth database and a publisher of its own, as on the
//       rigs: scans stored with their messages (the real store and builder),
//       drained through one broker; prints what went out.
//   capwatch-farm-bench plan-year --rooms 50 --runs 9
//       fills the farm's PostgreSQL (PG* environment) with a year of rooms'
//       caps and scans, then times the harvest-plan query.
#include "capwatch/daemon/common/time_text.h"
#include "capwatch/daemon/mqtt/messages.h"
#include "capwatch/daemon/mqtt/publisher.h"
#include "capwatch/storage/capture_set.h"
#include "capwatch/storage/farm_db.h"
#include "capwatch/storage/growth_db.h"

#include <CLI/CLI.hpp>
#include <libpq-fe.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <memory>
#include <random>
#include <thread>
#include <vector>

namespace {

using namespace capwatch;
using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

// One room's bed: `caps` caps growing at their own rates; a cap is picked at
// 45 mm and a new pin takes its place, so events flow as on a real bed.
struct Bed {
    struct Cap {
        int id;
        double x, y, d, rate_per_scan;
    };
    std::vector<Cap> caps;
    int next_id = 1;
    std::mt19937 rng;
    explicit Bed(int n, unsigned seed) : rng(seed) {
        for (int i = 0; i < n; ++i)
            caps.push_back(fresh(std::uniform_real_distribution<double>(10, 44)(rng)));
    }
    Cap fresh(double d) {
        std::uniform_real_distribution<double> u(0, 1);
        return {next_id++, -280 + 560 * u(rng), -140 + 1180 * u(rng), d, 0.1 + 0.2 * u(rng)};
    }
};

void store_scan(storage::GrowthDb& db, const app::MqttConfig& mqtt, Bed& bed, int n, double t0_s) {
    storage::ScanRecord rec;
    rec.scan_id = storage::scan_id_of(n);
    rec.started_s = t0_s + 600.0 * n;
    rec.started_at = app::utc_text(rec.started_s);
    rec.finished_at = app::utc_text(rec.started_s + 40);
    rec.frames = 17;
    rec.timing_json = "{}";
    rec.pipeline_version = "bench";
    rec.config_hash = "bench";
    std::vector<storage::ObservationRecord> obs;
    std::vector<storage::EventRecord> events;
    std::vector<storage::MushroomState> states;
    for (Bed::Cap& c : bed.caps) {
        c.d += c.rate_per_scan;
        if (c.d >= 45) {
            events.push_back({c.id, "harvested"});
            states.push_back({c.id, "harvested"});
            c = bed.fresh(8);
            events.push_back({c.id, "appeared"});
        }
        storage::ObservationRecord o;
        o.mushroom_id = c.id;
        o.x_mm = c.x;
        o.y_mm = c.y;
        o.diameter_mm = c.d;
        o.feret_mm = c.d;
        o.height_mm = 12 + c.d / 4;
        o.area_mm2 = 0.785 * c.d * c.d;
        o.flatness = 0.5;
        obs.push_back(o);
        states.push_back({c.id, c.d >= 40 ? "ready" : "growing"});
    }
    std::map<int, std::string> before;
    for (const auto& m : db.open_mushrooms())
        before[m.id] = m.state;
    db.store_scan(rec, obs, events, states, [&] { return app::mqtt::scan_messages(db, mqtt, rec, events, before); });
}

int publish(int port, int rooms, double hours, int caps, const std::filesystem::path& dir) {
    const int scans = static_cast<int>(std::lround(hours * 6));
    std::vector<std::unique_ptr<storage::GrowthDb>> dbs;
    std::vector<app::MqttConfig> configs;
    for (int r = 0; r < rooms; ++r) {
        char name[16];
        std::snprintf(name, sizeof name, "room-%02d", r + 1);
        std::filesystem::create_directories(dir / name);
        dbs.push_back(std::make_unique<storage::GrowthDb>(storage::GrowthDb::open(dir / name / "growth.db")));
        app::MqttConfig m;
        m.enabled = true;
        m.room = name;
        m.port = port;
        m.discovery = false;
        m.outbox_max_mb = 1e6;
        configs.push_back(m);
    }
    // The rooms' stores, two at a time (the machine's cores), then the
    // publishers drain every outbox into the broker at once.
    const auto t_store = Clock::now();
    std::vector<std::thread> workers;
    for (int w = 0; w < 2; ++w)
        workers.emplace_back([&, w] {
            for (int r = w; r < rooms; r += 2) {
                Bed bed(caps, static_cast<unsigned>(r + 1));
                for (int n = 1; n <= scans; ++n)
                    store_scan(*dbs[static_cast<size_t>(r)], configs[static_cast<size_t>(r)], bed, n, 1.75e9);
            }
        });
    for (auto& t : workers)
        t.join();
    const double store_s = seconds_since(t_store);
    long messages = 0;
    long long bytes = 0;
    for (const auto& db : dbs) {
        const auto st = db->outbox_stats();
        messages += st.pending;
        bytes += st.pending_bytes;
    }
    const auto t_pub = Clock::now();
    {
        std::vector<std::unique_ptr<app::mqtt::OutboxPublisher>> pubs;
        for (int r = 0; r < rooms; ++r)
            pubs.push_back(std::make_unique<app::mqtt::OutboxPublisher>(configs[static_cast<size_t>(r)],
                                                                        dir / configs[static_cast<size_t>(r)].room /
                                                                            "growth.db",
                                                                        "bench"));
        const auto pending = [&] {
            long n = 0;
            for (const auto& db : dbs)
                n += db->outbox_stats().pending;
            return n;
        };
        while (pending() > 0)
            std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    const double pub_s = seconds_since(t_pub);
    std::printf("farm publish: %d rooms x %d scans (%.1f h of a farm's time), %d caps a bed\n", rooms, scans, hours, caps);
    std::printf("  stored with their messages in %.1f s (the rooms' side, %.1f ms a scan on 2 threads)\n", store_s,
                1000 * store_s / (rooms * scans) * 2);
    std::printf("  %ld messages, %.1f MB, through the broker in %.1f s: %.0f messages/s, %.1f MB/s\n", messages,
                static_cast<double>(bytes) / 1e6, pub_s, messages / pub_s, static_cast<double>(bytes) / 1e6 / pub_s);
    return 0;
}

void exec_sql(PGconn* c, const char* sql) {
    PGresult* r = PQexec(c, sql);
    const ExecStatusType st = PQresultStatus(r);
    PQclear(r);
    if (st != PGRES_COMMAND_OK && st != PGRES_TUPLES_OK)
        throw std::runtime_error(std::string("plan-year: ") + PQerrorMessage(c));
}

int plan_year(int rooms, int runs) {
    { storage::FarmDb::open(""); } // the schema
    PGconn* c = PQconnectdb("");
    if (PQstatus(c) != CONNECTION_OK)
        throw std::runtime_error(std::string("plan-year: ") + PQerrorMessage(c));
    const auto t_fill = Clock::now();
    // A year per room: 52,560 scans, and ~15,600 caps (300 a flush, a flush
    // a week) of which the last 300 are on the bed.
    const std::string n = std::to_string(rooms);
    exec_sql(c, ("INSERT INTO rooms (room) SELECT 'room-' || lpad(r::text, 2, '0') FROM generate_series(1, " + n +
                 ") r ON CONFLICT DO NOTHING")
                    .c_str());
    exec_sql(c, ("INSERT INTO scans (room, scan_id, started_at, status, reason, frames, caps) "
                 "SELECT 'room-' || lpad(r::text, 2, '0'), lpad(s::text, 6, '0'), "
                 "timestamptz '2026-01-01' + s * interval '10 minutes', 'ok', '', 17, 300 "
                 "FROM generate_series(1, " + n + ") r, generate_series(1, 52560) s ON CONFLICT DO NOTHING")
                    .c_str());
    exec_sql(c, ("INSERT INTO mushrooms (room, id, state, x_mm, y_mm, diameter_mm, height_mm, growth_mm_per_h, "
                 "hours_to_ready, as_of) "
                 "SELECT 'room-' || lpad(r::text, 2, '0'), i, "
                 "CASE WHEN i <= 15300 THEN (CASE WHEN i % 40 = 0 THEN 'lost' ELSE 'harvested' END) "
                 "     WHEN i % 5 = 0 THEN 'ready' ELSE 'growing' END, "
                 "(i % 580) - 290, (i % 1200) - 150, 20 + (i % 25), 15, 0.5, "
                 "CASE WHEN i > 15300 AND i % 5 <> 0 THEN (i % 48) ELSE NULL END, "
                 "timestamptz '2026-12-31 23:50' "
                 "FROM generate_series(1, " + n + ") r, generate_series(1, 15600) i ON CONFLICT DO NOTHING")
                    .c_str());
    exec_sql(c, "ANALYZE");
    const double fill_s = seconds_since(t_fill);
    PQfinish(c);
    const storage::FarmDb db = storage::FarmDb::open("");
    std::vector<double> ms;
    size_t rows = 0;
    for (int i = 0; i < runs; ++i) {
        const auto t = Clock::now();
        rows = db.harvest_plan("2027-01-01T00:00:00Z").size();
        ms.push_back(1000 * seconds_since(t));
    }
    std::sort(ms.begin(), ms.end());
    std::printf("farm plan at a year: %d rooms, %d scans and %d caps each (filled in %.0f s)\n", rooms, 52560, 15600,
                fill_s);
    std::printf("  harvest plan: %zu rooms in %.1f ms (median of %d; min %.1f, max %.1f)\n", rows, ms[ms.size() / 2], runs,
                ms.front(), ms.back());
    return 0;
}

} // namespace

int main(int argc, char** argv) {
    CLI::App cli{"capwatch-farm-bench: the farm view at scale"};
    cli.require_subcommand(1);
    int port = 1883, rooms = 50, caps = 300, runs = 9;
    double hours = 6;
    std::filesystem::path dir = "farm-bench";
    auto* pub = cli.add_subcommand("publish", "rooms' scans through one broker");
    pub->add_option("--broker-port", port)->required();
    pub->add_option("--rooms", rooms)->check(CLI::Range(1, 1000));
    pub->add_option("--hours", hours)->check(CLI::Range(0.2, 24.0 * 365));
    pub->add_option("--caps", caps)->check(CLI::Range(1, 5000));
    pub->add_option("--dir", dir);
    auto* plan = cli.add_subcommand("plan-year", "the harvest plan's query over a year of data (PG* environment)");
    plan->add_option("--rooms", rooms)->check(CLI::Range(1, 99));
    plan->add_option("--runs", runs)->check(CLI::Range(1, 1000));
    CLI11_PARSE(cli, argc, argv);
    spdlog::set_level(spdlog::level::warn);
    try {
        return *pub ? publish(port, rooms, hours, caps, dir) : plan_year(rooms, runs);
    } catch (const std::exception& e) {
        std::fprintf(stderr, "capwatch-farm-bench: %s\n", e.what());
        return 1;
    }
}
