#include "capwatch/daemon/mqtt/messages.h"

#include "capwatch/daemon/common/views.h"

#include <cmath>

namespace capwatch::app::mqtt {

namespace {

// Millimetres to 0.1 mm in JSON: the database's own resolution, and a third
// fewer bytes a message than doubles printed in full.
double tenth(double mm) { return std::round(mm * 10.0) / 10.0; }

Json header(const MqttConfig& mqtt, const std::string& scan_id, int seq, const char* kind) {
    return {{"v", kPayloadVersion},
            {"msg_id", message_id(mqtt.room, scan_id, seq)},
            {"room", mqtt.room},
            {"scan_id", scan_id},
            {"seq", seq},
            {"type", kind}};
}

Json cap_json(const storage::MushroomRow& m) {
    return {{"id", m.id},
            {"state", m.state},
            {"x_mm", tenth(m.x_mm)},
            {"y_mm", tenth(m.y_mm)},
            {"diameter_mm", tenth(m.diameter_mm)},
            {"height_mm", tenth(m.height_mm)},
            {"last_seen", m.last_seen}};
}

storage::OutboxMessage message(const MqttConfig& mqtt, const char* leaf, const Json& payload, bool retain) {
    storage::OutboxMessage m;
    m.msg_id = payload.at("msg_id").get<std::string>();
    m.kind = leaf;
    m.topic = mqtt.topic(leaf);
    m.payload = payload.dump();
    m.qos = 1;
    m.retain = retain;
    return m;
}

} // namespace

std::string message_id(const std::string& room, const std::string& scan_id, int seq) {
    return room + "/" + scan_id + "/" + std::to_string(seq);
}

std::vector<storage::OutboxMessage> scan_messages(const storage::GrowthDb& db, const MqttConfig& mqtt,
                                                  const storage::ScanRecord& scan,
                                                  const std::vector<storage::EventRecord>& events,
                                                  const std::map<int, std::string>& states_before,
                                                  const ReadinessRule& rule) {
    std::vector<storage::OutboxMessage> out;
    std::vector<storage::MushroomRow> on_bed = db.mushrooms(std::string("growing"));
    const std::vector<storage::MushroomRow> ready = db.mushrooms(std::string("ready"));
    on_bed.insert(on_bed.end(), ready.begin(), ready.end());

    Json s = header(mqtt, scan.scan_id, 1, "scan");
    s["started_at"] = scan.started_at;
    s["finished_at"] = scan.finished_at;
    s["status"] = scan.status;
    s["reason"] = scan.reason;
    s["frames"] = scan.frames;
    s["caps_on_bed"] = on_bed.size();
    s["ready_now"] = ready.size();
    Json caps = Json::array();
    for (const auto& m : on_bed) {
        const GrowthFigures g = growth_of(db, m.id, rule);
        Json c = cap_json(m);
        c["seen"] = m.last_seen == scan.started_at;
        c["growth_mm_per_h"] = std::round(g.rate_mm_per_h * 1000.0) / 1000.0;
        c["hours_to_ready"] = m.state == "ready" ? Json(0.0) : g.hours_to_target >= 0 ? Json(tenth(g.hours_to_target)) : Json();
        caps.push_back(std::move(c));
    }
    s["caps"] = std::move(caps);
    out.push_back(message(mqtt, "scan", s, false));
    if (scan.status == "failed")
        return out; // nothing on the bed changed

    Json h = header(mqtt, scan.scan_id, 2, "harvest");
    h["at"] = scan.started_at;
    h["coordinates"] = "bed mm (capture-format.md)";
    Json list = Json::array();
    for (const auto& m : harvest_order(ready))
        list.push_back(cap_json(m));
    h["ready"] = std::move(list);
    out.push_back(message(mqtt, "harvest", h, true));

    int seq = 3;
    const auto event = [&](int id, const std::string& kind) {
        Json e = header(mqtt, scan.scan_id, seq++, "event");
        e["event"] = kind;
        e["at"] = scan.started_at;
        const auto m = db.mushroom(id);
        e["mushroom"] = m ? cap_json(*m) : Json{{"id", id}};
        out.push_back(message(mqtt, "event", e, false));
    };
    for (const auto& e : events)
        if (e.kind != "missing") // a cap unseen once is not news; lost is
            event(e.mushroom_id, e.kind);
    for (const auto& m : ready) {
        const auto before = states_before.find(m.id);
        if (m.last_seen == scan.started_at && (before == states_before.end() || before->second != "ready"))
            event(m.id, "ready");
    }
    return out;
}

Json status_payload(const storage::GrowthDb& db, const MqttConfig& mqtt, const StatusInputs& in,
                    const std::string& now_utc, const ReadinessRule& rule) {
    const Json summary = bed_summary_json(db, rule);
    const auto last = db.scans(1);
    const std::string last_id = last.empty() ? std::string() : last.back().scan_id;
    Json s = header(mqtt, last_id, 0, "status");
    s["state"] = "online";
    s["at"] = now_utc;
    s["last_scan"] = last.empty() ? Json()
                                  : Json{{"scan_id", last.back().scan_id},
                                         {"started_at", last.back().started_at},
                                         {"status", last.back().status},
                                         {"reason", last.back().reason},
                                         {"caps", last.back().mushrooms}};
    s["next_scan_at"] = in.next_scan_at.empty() ? Json() : Json(in.next_scan_at);
    s["caps_on_bed"] = summary["caps_on_bed"];
    s["ready_now"] = summary["ready_now"];
    s["ready_within_24h"] = summary["ready_within_24h"];
    s["self_test"] = {{"ok", in.self_test_ok}, {"failed", in.self_test_failed}};
    // The rig is healthy when it booted clean and its last scan did not fail.
    std::string problem;
    if (!in.self_test_ok)
        problem = "self-test failed";
    else if (in.failures_in_a_row > 0)
        problem = std::to_string(in.failures_in_a_row) + " failed scan(s) in a row";
    s["rig"] = {{"ok", problem.empty()}, {"problem", problem}};
    s["outbox"] = {{"pending", in.outbox.pending},
                   {"dropped_scans", in.outbox.dropped_scans},
                   {"sent", in.outbox.sent}};
    return s;
}

std::string offline_payload(const MqttConfig& mqtt) {
    return Json{{"v", kPayloadVersion}, {"room", mqtt.room}, {"type", "status"}, {"state", "offline"}}.dump();
}

std::vector<Discovery> discovery_configs(const MqttConfig& mqtt, const std::string& version) {
    const std::string node = "capwatch_" + mqtt.room;
    const Json device = {{"identifiers", Json::array({node})},
                         {"name", "capwatch " + mqtt.room},
                         {"manufacturer", "capwatch"},
                         {"model", "ZED Mini on a GRBL rail"},
                         {"sw_version", version}};
    const Json availability = Json::array({{{"topic", mqtt.topic("status")},
                                            {"value_template", "{{ value_json.state }}"},
                                            {"payload_available", "online"},
                                            {"payload_not_available", "offline"}}});
    struct Entity {
        const char* component;
        const char* object;
        const char* name;
        const char* value_template;
        const char* unit;          // empty: none
        const char* device_class;  // empty: none
    };
    const Entity entities[] = {
        {"sensor", "caps_on_bed", "Caps on the bed", "{{ value_json.caps_on_bed }}", "caps", ""},
        {"sensor", "ready_now", "Caps ready now", "{{ value_json.ready_now }}", "caps", ""},
        {"sensor", "ready_within_24h", "Caps ready within 24 h", "{{ value_json.ready_within_24h }}", "caps", ""},
        {"sensor", "last_scan", "Last scan", "{{ value_json.last_scan.status if value_json.last_scan else 'none' }}", "",
         ""},
        {"sensor", "next_scan", "Next scan", "{{ value_json.next_scan_at }}", "", "timestamp"},
        {"binary_sensor", "rig_problem", "Rig problem", "{{ 'OFF' if value_json.rig.ok else 'ON' }}", "", "problem"},
    };
    std::vector<Discovery> out;
    for (const Entity& e : entities) {
        Json p = {{"name", e.name},
                  {"unique_id", node + "_" + e.object},
                  {"object_id", node + "_" + e.object},
                  {"state_topic", mqtt.topic("status")},
                  {"value_template", e.value_template},
                  {"availability", availability},
                  {"device", device}};
        if (*e.unit) {
            p["unit_of_measurement"] = e.unit;
            p["state_class"] = "measurement";
        }
        if (*e.device_class)
            p["device_class"] = e.device_class;
        if (std::string(e.component) == "binary_sensor") {
            p["payload_on"] = "ON";
            p["payload_off"] = "OFF";
        }
        out.push_back({mqtt.discovery_prefix + "/" + e.component + "/" + node + "/" + e.object + "/config", std::move(p)});
    }
    return out;
}

} // namespace capwatch::app::mqtt
