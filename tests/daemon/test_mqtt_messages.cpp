// The room's MQTT config, payloads and Home Assistant discovery configs.
#include "capwatch/daemon/common/config.h"
#include "capwatch/daemon/mqtt/messages.h"

#include "room_scans.h"
#include "temp_dir.h"

#include <catch2/catch.hpp>
#include <nlohmann/json.hpp>

#include <regex>
#include <set>

using namespace capwatch;
using Catch::Matchers::Contains;
using nlohmann::json;

TEST_CASE("mqtt config: a room name is required, and a broker off loopback needs TLS or allow_plaintext",
          "[config][mqtt]") {
    const app::Config c = app::parse_config("mqtt:\n  enabled: true\n  room: room-7\n", "m.yaml");
    CHECK(c.mqtt.enabled);
    CHECK(c.mqtt.port == 1883);
    CHECK(c.mqtt.topic("status") == "capwatch/room-7/status");
    CHECK(c.mqtt.effective_client_id("capwatch-room-7") == "capwatch-room-7");
    CHECK_THROWS_WITH(app::parse_config("mqtt:\n  enabled: true\n", "a.yaml"), Contains("mqtt.room") && Contains("required"));
    CHECK_THROWS_WITH(app::parse_config("mqtt:\n  enabled: true\n  room: a/b\n", "b.yaml"), Contains("mqtt.room"));
    CHECK_THROWS_WITH(app::parse_config("mqtt:\n  enabled: true\n  room: r\n  host: broker.farm.lan\n", "c.yaml"),
                      Contains("c.yaml") && Contains("mqtt.ca_file") && Contains("allow_plaintext"));
    const app::Config plain = app::parse_config(
        "mqtt:\n  enabled: true\n  room: r\n  host: broker.farm.lan\n  allow_plaintext: true\n", "d.yaml");
    CHECK(plain.mqtt.host == "broker.farm.lan");
    const app::Config tls =
        app::parse_config("mqtt:\n  enabled: true\n  room: r\n  host: broker.farm.lan\n  ca_file: /etc/ca.pem\n", "e.yaml");
    CHECK(tls.mqtt.port == 8883);
    CHECK_THROWS_WITH(app::parse_config("mqtt:\n  room: r\n  ca_file: /ca\n  cert_file: /c\n", "f.yaml"),
                      Contains("key_file") && Contains("together"));
    CHECK_THROWS_WITH(app::parse_config("mqtt:\n  room: r\n  keepalive: 3\n", "g.yaml"),
                      Contains("mqtt.keepalive: unknown key"));
}

TEST_CASE("mqtt payloads: a scan's summary, harvest list and events carry stable ids and its caps",
          "[mqtt]") {
    testing::TempDir dir("mqtt-msg");
    storage::GrowthDb db = storage::GrowthDb::open(dir / "growth.db");
    const app::MqttConfig mqtt = testing::room_mqtt("r1", 1883);
    std::vector<json> all;
    for (int n = 1; n <= 40; ++n) {
        const int64_t after = [&] {
            const auto rows = db.outbox_after(0, 100000);
            return rows.empty() ? int64_t{0} : rows.back().seq;
        }();
        testing::store_room_scan(db, mqtt, n, 5, true);
        for (const auto& m : db.outbox_after(after, 1000)) {
            json j = json::parse(m.payload);
            CHECK(j["v"] == app::mqtt::kPayloadVersion);
            CHECK(j["msg_id"] == m.msg_id);
            CHECK(m.topic == "capwatch/r1/" + j["type"].get<std::string>());
            CHECK(m.msg_id == "r1/" + j["scan_id"].get<std::string>() + "/" + std::to_string(j["seq"].get<int>()));
            all.push_back(std::move(j));
        }
    }
    std::set<std::string> ids;
    for (const auto& j : all)
        CHECK(ids.insert(j["msg_id"].get<std::string>()).second); // unique

    const auto of = [&](const std::string& scan_id, const std::string& type) {
        std::vector<json> out;
        for (const auto& j : all)
            if (j["scan_id"] == scan_id && j["type"] == type)
                out.push_back(j);
        return out;
    };
    const auto first = of("000001", "scan");
    REQUIRE(first.size() == 1);
    CHECK(first[0]["seq"] == 1);
    CHECK(first[0]["caps_on_bed"] == 5);
    CHECK(first[0]["caps"].size() == 5);
    CHECK(first[0]["caps"][0]["seen"] == true);
    CHECK(first[0]["caps"][0]["diameter_mm"] == Approx(23.0));
    CHECK(of("000001", "event").size() == 5); // five appeared
    CHECK(of("000001", "harvest").size() == 1);

    // Each cap makes exactly one "ready" event, in the scan it crossed 40 mm,
    // and one "harvested" event carrying its latest measurements.
    std::map<int, int> ready, harvested;
    for (const auto& j : all)
        if (j["type"] == "event") {
            const int id = j["mushroom"]["id"];
            if (j["event"] == "ready") {
                ++ready[id];
                CHECK(j["mushroom"]["diameter_mm"].get<double>() >= 40.0);
            }
            if (j["event"] == "harvested") {
                ++harvested[id];
                CHECK(j["scan_id"] == storage::scan_id_of(10 + id));
                CHECK(j["mushroom"]["state"] == "harvested");
                CHECK(j["mushroom"].contains("x_mm"));
            }
        }
    // Cap k is 20 + 2 n + k mm: it passes 40 mm before it is picked at 10 + k.
    CHECK(ready == std::map<int, int>{{1, 1}, {2, 1}, {3, 1}, {4, 1}, {5, 1}});
    CHECK(harvested == std::map<int, int>{{1, 1}, {2, 1}, {3, 1}, {4, 1}, {5, 1}});
    // The retained harvest list is the ready caps in rail order.
    const auto h = of("000014", "harvest");
    REQUIRE(h.size() == 1);
    REQUIRE(h[0]["ready"].size() == 1);
    CHECK(h[0]["ready"][0]["id"] == 5);
}

TEST_CASE("mqtt discovery: every config has what Home Assistant's discovery schema requires", "[mqtt]") {
    app::MqttConfig mqtt = testing::room_mqtt("room-3", 1883);
    const auto configs = app::mqtt::discovery_configs(mqtt, "0.1.0");
    // The status payload each template reads.
    testing::TempDir dir("mqtt-ha");
    storage::GrowthDb db = storage::GrowthDb::open(dir / "growth.db");
    testing::store_room_scan(db, mqtt, 1);
    app::mqtt::StatusInputs in;
    in.next_scan_at = "2025-03-18T08:10:00Z";
    const json status = app::mqtt::status_payload(db, mqtt, in, "2025-03-18T08:01:00Z");

    const std::regex topic(R"(homeassistant/(sensor|binary_sensor)/capwatch_room-3/([a-z0-9_]+)/config)");
    std::set<std::string> unique_ids;
    int sensors = 0, binary = 0;
    for (const auto& d : configs) {
        std::smatch m;
        REQUIRE(std::regex_match(d.topic, m, topic));
        const json& p = d.payload;
        INFO(d.topic);
        CHECK(p["name"].is_string());
        CHECK(p["state_topic"] == "capwatch/room-3/status"); // required for sensor and binary_sensor
        CHECK(unique_ids.insert(p["unique_id"].get<std::string>()).second);
        // device: needs identifiers (or connections), and works only with unique_id.
        REQUIRE(p["device"]["identifiers"].is_array());
        CHECK(p["device"]["identifiers"][0] == "capwatch_room-3");
        REQUIRE(p["availability"].is_array());
        CHECK(p["availability"][0]["topic"] == "capwatch/room-3/status");
        CHECK(p["availability"][0]["payload_not_available"] == "offline");
        CHECK(status["state"] == p["availability"][0]["payload_available"]);
        // The template reads a field the status payload has.
        const std::string tpl = p["value_template"];
        std::smatch field;
        REQUIRE(std::regex_search(tpl, field, std::regex(R"(value_json\.([a-z_0-9]+))")));
        CHECK(status.contains(field[1].str()));
        if (m[1] == "binary_sensor") {
            ++binary;
            CHECK(p["device_class"] == "problem");
            CHECK(p["payload_on"] == "ON");
            CHECK(p["payload_off"] == "OFF");
        } else {
            ++sensors;
        }
        if (m[2] == "next_scan")
            CHECK(p["device_class"] == "timestamp");
    }
    CHECK(sensors == 5);
    CHECK(binary == 1);
    CHECK(status["caps_on_bed"] == 5);
    CHECK(status["next_scan_at"] == "2025-03-18T08:10:00Z");
    CHECK(status["rig"]["ok"] == true);
    in.failures_in_a_row = 2;
    CHECK(app::mqtt::status_payload(db, mqtt, in, "x")["rig"]["problem"] == "2 failed scan(s) in a row");
}

TEST_CASE("The farm server's config and the Jetson config's mqtt section are valid", "[config][mqtt]") {
    const app::Config farm = app::load_config(std::string(CAPWATCH_SOURCE_DIR) + "/config/farm.yaml");
    CHECK(farm.farm.postgres == "dbname=capwatch");
    CHECK(farm.mqtt.effective_client_id("x") == "capwatch-farm");
    const app::Config rig = app::load_config(std::string(CAPWATCH_SOURCE_DIR) + "/config/capwatch.yaml");
    CHECK_FALSE(rig.mqtt.enabled);
    CHECK(rig.mqtt.port == 8883);
    CHECK_FALSE(rig.mqtt.ca_file.empty());
}
