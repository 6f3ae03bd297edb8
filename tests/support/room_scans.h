#pragma once
// Scans of a made-up room stored straight into a growth database with their
// MQTT messages, as capwatchd's store does, for the outbox, broker and farm
// tests: no rendering, so hundreds of scans take a second.

#include "capwatch/daemon/common/config.h"
#include "capwatch/daemon/common/time_text.h"
#include "capwatch/daemon/mqtt/messages.h"
#include "capwatch/storage/capture_set.h"
#include "capwatch/storage/growth_db.h"

#include <map>
#include <string>
#include <vector>

namespace capwatch::testing {

inline app::MqttConfig room_mqtt(const std::string& room, int port) {
    app::MqttConfig m;
    m.enabled = true;
    m.room = room;
    m.port = port;
    m.keepalive_s = 5;
    m.ack_timeout_s = 2;
    m.reconnect_max_s = 0.5;
    m.discovery = false;
    return m;
}

// Scan `n` (1-based) of a bed whose caps 1..caps grow 2 mm a scan from
// 20 mm (ready at 40 mm); cap k is picked (harvested) at scan 10 + k when `picking`.
inline void store_room_scan(storage::GrowthDb& db, const app::MqttConfig& mqtt, int n, int caps = 5,
                            bool picking = false, double t0_s = 1.7e9) {
    storage::ScanRecord rec;
    rec.scan_id = storage::scan_id_of(n);
    rec.started_s = t0_s + 600.0 * (n - 1);
    rec.started_at = app::utc_text(rec.started_s);
    rec.finished_at = app::utc_text(rec.started_s + 30);
    rec.frames = 17;
    rec.timing_json = "{}";
    rec.pipeline_version = "test";
    rec.config_hash = "test";
    std::vector<storage::ObservationRecord> obs;
    std::vector<storage::EventRecord> events;
    std::vector<storage::MushroomState> states;
    for (int k = 1; k <= caps; ++k) {
        const bool gone = picking && n > 10 + k;
        if (gone)
            continue;
        if (picking && n == 10 + k) {
            events.push_back({k, "harvested"});
            states.push_back({k, "harvested"});
            continue;
        }
        storage::ObservationRecord o;
        o.mushroom_id = k;
        o.x_mm = -200 + 60.0 * k;
        o.y_mm = 100.0 * k;
        o.diameter_mm = 20 + 2.0 * n + k;
        o.feret_mm = o.diameter_mm;
        o.height_mm = 15;
        o.area_mm2 = 3.14 * o.diameter_mm * o.diameter_mm / 4;
        o.flatness = 0.5;
        obs.push_back(o);
        if (n == 1)
            events.push_back({k, "appeared"});
        states.push_back({k, o.diameter_mm >= 40 ? "ready" : "growing"});
    }
    std::map<int, std::string> before;
    for (const auto& m : db.open_mushrooms())
        before[m.id] = m.state;
    db.store_scan(rec, obs, events, states, [&] { return app::mqtt::scan_messages(db, mqtt, rec, events, before); });
}

} // namespace capwatch::testing
