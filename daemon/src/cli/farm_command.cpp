// `capwatch farm`: the farm-wide view over every room's messages.
#include "capwatch/daemon/cli/commands.h"
#include "capwatch/daemon/farm/ingest.h"
#include "capwatch/daemon/mqtt/publisher.h"
#include "capwatch/storage/farm_db.h"

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <atomic>
#include <csignal>
#include <cstdio>

namespace capwatch::app {

namespace {

using Json = nlohmann::ordered_json;

std::atomic<bool> g_farm_stop{false};
extern "C" void on_farm_signal(int) { g_farm_stop = true; }

std::string conninfo_of(const Config& config, const FarmOptions& o) {
    return o.postgres ? *o.postgres : config.farm.postgres;
}

int ingest(const Config& config, const FarmOptions& o) {
    struct sigaction sa {};
    sa.sa_handler = on_farm_signal;
    sigemptyset(&sa.sa_mask);
    for (const int sig : {SIGTERM, SIGINT})
        sigaction(sig, &sa, nullptr);
    std::signal(SIGPIPE, SIG_IGN); // a broker that hangs up is an error on its socket

    MqttConfig broker = config.mqtt;
    if (o.broker_host)
        broker.host = *o.broker_host;
    if (o.broker_port)
        broker.port = *o.broker_port;
    farm::IngestOptions in;
    in.broker = mqtt::room_client_options(broker);
    in.broker.will.reset(); // the farm is a consumer: no status of its own
    in.broker.client_id = broker.effective_client_id("capwatch-farm");
    in.topic_prefix = broker.topic_prefix;
    in.conninfo = conninfo_of(config, o);
    in.run_for_s = o.run_for_s;
    in.idle_exit_s = o.idle_exit_s;
    const farm::IngestStats st = farm::run_ingest(in, g_farm_stop);
    std::printf("farm ingest: %ld received, %ld stored, %ld duplicates, %ld rejected\n", st.received, st.stored,
                st.duplicates, st.rejected);
    return 0;
}

int plan(const Config& config, const FarmOptions& o) {
    const storage::FarmDb db = storage::FarmDb::open(conninfo_of(config, o));
    const auto rows = db.harvest_plan(o.at.value_or(""));
    if (o.json) {
        Json list = Json::array();
        for (const auto& r : rows)
            list.push_back({{"room", r.room},
                            {"ready_now", r.ready_now},
                            {"within_6h", r.within_6h},
                            {"within_12h", r.within_12h},
                            {"within_24h", r.within_24h}});
        std::printf("%s\n", Json{{"plan", list}}.dump(2).c_str());
        return 0;
    }
    std::printf("%-16s %9s %9s %9s %9s\n", "room", "ready now", "+6 h", "+12 h", "+24 h");
    long total[4] = {0, 0, 0, 0};
    for (const auto& r : rows) {
        std::printf("%-16s %9ld %9ld %9ld %9ld\n", r.room.c_str(), r.ready_now, r.within_6h, r.within_12h, r.within_24h);
        total[0] += r.ready_now;
        total[1] += r.within_6h;
        total[2] += r.within_12h;
        total[3] += r.within_24h;
    }
    std::printf("%-16s %9ld %9ld %9ld %9ld\n", "farm", total[0], total[1], total[2], total[3]);
    std::printf("(+N h: growing caps forecast ready within N h, from each cap's growth rate)\n");
    return 0;
}

int rooms(const Config& config, const FarmOptions& o) {
    const storage::FarmDb db = storage::FarmDb::open(conninfo_of(config, o));
    const auto rows = db.rooms(o.stale_after_min.value_or(config.farm.stale_after_min));
    if (o.json) {
        Json list = Json::array();
        for (const auto& r : rows)
            if (!o.stale_only || !r.why_stale.empty())
                list.push_back({{"room", r.room},
                                {"state", r.state},
                                {"last_scan_id", r.last_scan_id},
                                {"last_scan_status", r.last_scan_status},
                                {"last_scan_at", r.last_scan_at},
                                {"next_scan_at", r.next_scan_at},
                                {"last_heard", r.last_heard},
                                {"rig_ok", r.rig_ok},
                                {"stale", !r.why_stale.empty()},
                                {"why", r.why_stale}});
        std::printf("%s\n", Json{{"rooms", list}}.dump(2).c_str());
        return 0;
    }
    std::printf("%-16s %-8s %-8s %-22s %-22s %s\n", "room", "state", "scan", "last scan", "last heard", "attention");
    for (const auto& r : rows)
        if (!o.stale_only || !r.why_stale.empty())
            std::printf("%-16s %-8s %-8s %-22s %-22s %s\n", r.room.c_str(), r.state.c_str(), r.last_scan_status.c_str(),
                        r.last_scan_at.c_str(), r.last_heard.c_str(), r.why_stale.empty() ? "-" : r.why_stale.c_str());
    return 0;
}

int history(const Config& config, const FarmOptions& o) {
    const storage::FarmDb db = storage::FarmDb::open(conninfo_of(config, o));
    const auto rows = db.history(o.room, o.id);
    if (rows.empty()) {
        std::fprintf(stderr, "capwatch farm history: no mushroom %d in room %s\n", o.id, o.room.c_str());
        return 1;
    }
    if (o.json) {
        Json list = Json::array();
        for (const auto& r : rows)
            list.push_back({{"scan_id", r.scan_id},
                            {"at", r.at},
                            {"x_mm", r.x_mm},
                            {"y_mm", r.y_mm},
                            {"diameter_mm", r.diameter_mm},
                            {"height_mm", r.height_mm}});
        std::printf("%s\n", Json{{"room", o.room}, {"id", o.id}, {"observations", list}}.dump(2).c_str());
        return 0;
    }
    std::printf("room %s, mushroom %d: %zu observations\n%-8s %-22s %8s %8s %8s %8s\n", o.room.c_str(), o.id,
                rows.size(), "scan", "at", "x_mm", "y_mm", "diam_mm", "height");
    for (const auto& r : rows)
        std::printf("%-8s %-22s %8.1f %8.1f %8.1f %8.1f\n", r.scan_id.c_str(), r.at.c_str(), r.x_mm, r.y_mm,
                    r.diameter_mm, r.height_mm);
    return 0;
}

} // namespace

int run_farm(const Config& config, const FarmOptions& options) {
    if (options.action == "ingest")
        return ingest(config, options);
    if (options.action == "plan")
        return plan(config, options);
    if (options.action == "rooms")
        return rooms(config, options);
    if (options.action == "history")
        return history(config, options);
    std::fprintf(stderr, "capwatch farm: unknown action '%s'\n", options.action.c_str());
    return 2;
}

} // namespace capwatch::app
