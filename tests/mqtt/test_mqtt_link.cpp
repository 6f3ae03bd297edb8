// The room's MQTT link against a real Mosquitto broker: order and
// at-least-once delivery through a broker crash, a long outage, a daemon
// restart, a connection dropped or stalled by a proxy; TLS and passwords;
// the retained status, its last will, and the discovery configs.
#include "capwatch/daemon/mqtt/messages.h"
#include "capwatch/daemon/mqtt/publisher.h"

#include "mqtt_broker.h"
#include "room_scans.h"
#include "temp_dir.h"

#include <catch2/catch.hpp>
#include <nlohmann/json.hpp>

#include <cstdlib>
#include <fstream>
#include <set>

using namespace capwatch;
using testing::MosquittoBroker;
using testing::Subscriber;
using testing::wait_for;
using nlohmann::json;

namespace {

// The scan and event messages that `scans` scans of room `room` make, in
// order, from a database of their own with no publisher (their ids and
// payloads are deterministic). Harvest lists are left out: an unsent one is
// replaced by the next, so how many go depends on timing.
std::vector<std::string> expected_ids(const std::string& room, int scans) {
    testing::TempDir dir("mqtt-expected");
    storage::GrowthDb db = storage::GrowthDb::open(dir / "growth.db");
    const app::MqttConfig mqtt = testing::room_mqtt(room, 1);
    for (int n = 1; n <= scans; ++n)
        testing::store_room_scan(db, mqtt, n, 5, true);
    std::vector<std::string> ids;
    for (const auto& m : db.outbox_after(0, 1 << 30))
        if (m.kind != "harvest")
            ids.push_back(m.msg_id);
    return ids;
}

struct Arrivals {
    std::vector<std::string> first_seen; // scan and event ids, duplicates dropped, in arrival order
    size_t duplicates = 0;
    size_t harvests = 0;
};

Arrivals arrivals(const Subscriber& sub) {
    Arrivals a;
    std::set<std::string> seen;
    for (const auto& m : sub.messages()) {
        const json j = json::parse(m.payload);
        if (j["type"] == "harvest")
            ++a.harvests;
        if (j["type"] != "scan" && j["type"] != "event")
            continue;
        if (seen.insert(j["msg_id"].get<std::string>()).second)
            a.first_seen.push_back(j["msg_id"]);
        else
            ++a.duplicates;
    }
    return a;
}

// Makes the test subscriber's persistent session on the broker and stops
// the broker cleanly (its session saved), so that the broker queues for
// the subscriber whatever arrives once it runs again.
void make_session_then_stop(MosquittoBroker& broker, const std::string& pattern) {
    { Subscriber sub(broker.port(), pattern); }
    broker.kill(SIGTERM);
}

int run(const std::string& command) { return std::system(command.c_str()); }

} // namespace

TEST_CASE("mqtt link: every message reaches the broker in order, through a broker killed with SIGKILL and restarted",
          "[broker]") {
    testing::TempDir dir("mqtt-kill");
    MosquittoBroker broker;
    Subscriber sub(broker.port(), "capwatch/r1/+");
    storage::GrowthDb db = storage::GrowthDb::open(dir / "growth.db");
    const app::MqttConfig mqtt = testing::room_mqtt("r1", broker.port());
    app::mqtt::OutboxPublisher pub(mqtt, dir / "growth.db", "test");
    const int scans = 30;
    for (int n = 1; n <= scans; ++n) {
        testing::store_room_scan(db, mqtt, n, 5, true);
        pub.wake();
        if (n == 10) {
            // Everything so far has arrived; the crash takes the broker away
            // while scans 11-17 are stored.
            REQUIRE(wait_for([&] { return db.outbox_stats().pending == 0; }, 30));
            broker.kill(SIGKILL);
        }
        if (n == 17) {
            CHECK(db.outbox_stats().pending > 0);
            CHECK_FALSE(pub.stats().connected);
            broker.start();
        }
        std::this_thread::sleep_for(std::chrono::milliseconds(30));
    }
    REQUIRE(wait_for([&] { return db.outbox_stats().pending == 0; }, 60));
    const std::vector<std::string> expected = expected_ids("r1", scans);
    REQUIRE(wait_for([&] { return arrivals(sub).first_seen.size() >= expected.size(); }, 30));
    const Arrivals a = arrivals(sub);
    CHECK(a.first_seen == expected); // in order, each at least once; exactly once after dropping duplicates
    CHECK(a.harvests >= 1);
    CHECK(pub.stats().connections >= 2);
    CHECK(db.outbox_stats().sent >= static_cast<long long>(expected.size()));
}

TEST_CASE("mqtt link: a broker away for many scans gets them all, in order, once it is back", "[broker]") {
    testing::TempDir dir("mqtt-away");
    MosquittoBroker broker;
    make_session_then_stop(broker, "capwatch/r2/+");
    storage::GrowthDb db = storage::GrowthDb::open(dir / "growth.db");
    const app::MqttConfig mqtt = testing::room_mqtt("r2", broker.port());
    app::mqtt::OutboxPublisher pub(mqtt, dir / "growth.db", "test");
    const int scans = 60;
    for (int n = 1; n <= scans; ++n)
        testing::store_room_scan(db, mqtt, n, 5, true);
    std::this_thread::sleep_for(std::chrono::seconds(1));
    CHECK_FALSE(pub.stats().connected);
    CHECK_THAT(pub.stats().last_error, Catch::Matchers::Contains("127.0.0.1:" + std::to_string(broker.port())));
    const long waiting = db.outbox_stats().pending;
    CHECK(waiting > scans); // summaries, events and the newest harvest list

    broker.start();
    Subscriber sub(broker.port(), "capwatch/r2/+");
    pub.wake();
    REQUIRE(wait_for([&] { return db.outbox_stats().pending == 0; }, 60));
    const std::vector<std::string> expected = expected_ids("r2", scans);
    REQUIRE(wait_for([&] { return arrivals(sub).first_seen.size() >= expected.size(); }, 30));
    const Arrivals a = arrivals(sub);
    CHECK(a.first_seen == expected);
    CHECK(a.harvests == 1); // only the newest unsent list was kept
}

TEST_CASE("mqtt link: a daemon restarted with an unsent outbox sends it", "[broker]") {
    testing::TempDir dir("mqtt-restart");
    MosquittoBroker broker;
    make_session_then_stop(broker, "capwatch/r3/+");
    const app::MqttConfig mqtt = testing::room_mqtt("r3", broker.port());
    {
        storage::GrowthDb db = storage::GrowthDb::open(dir / "growth.db");
        app::mqtt::OutboxPublisher pub(mqtt, dir / "growth.db", "test");
        for (int n = 1; n <= 12; ++n)
            testing::store_room_scan(db, mqtt, n, 5, true);
    } // the daemon stops with its outbox unsent
    storage::GrowthDb db = storage::GrowthDb::open(dir / "growth.db");
    CHECK(db.outbox_stats().pending > 12);
    broker.start();
    Subscriber sub(broker.port(), "capwatch/r3/+");
    app::mqtt::OutboxPublisher pub(mqtt, dir / "growth.db", "test");
    REQUIRE(wait_for([&] { return db.outbox_stats().pending == 0; }, 60));
    const std::vector<std::string> expected = expected_ids("r3", 12);
    REQUIRE(wait_for([&] { return arrivals(sub).first_seen.size() >= expected.size(); }, 30));
    CHECK(arrivals(sub).first_seen == expected);
}

TEST_CASE("mqtt link: connections dropped and stalled by a proxy lose nothing and keep the order", "[broker]") {
    testing::TempDir dir("mqtt-proxy");
    MosquittoBroker broker;
    Subscriber sub(broker.port(), "capwatch/r4/+");
    testing::TcpProxy proxy(broker.port());
    storage::GrowthDb db = storage::GrowthDb::open(dir / "growth.db");
    app::MqttConfig mqtt = testing::room_mqtt("r4", proxy.port());
    mqtt.ack_timeout_s = 1; // a stall is noticed within a second
    mqtt.inflight = 50;
    app::mqtt::OutboxPublisher pub(mqtt, dir / "growth.db", "test");
    const int scans = 40;
    for (int n = 1; n <= scans; ++n) {
        testing::store_room_scan(db, mqtt, n, 5, true);
        pub.wake();
        if (n % 10 == 5) {
            // Mid-stream, on a live connection: whatever is in flight goes again.
            REQUIRE(wait_for([&] { return pub.stats().connected; }, 20));
            proxy.drop();
        }
        if (n == 20) {
            REQUIRE(wait_for([&] { return pub.stats().connected; }, 20));
            proxy.stall(true); // scan 20's messages go in and no PUBACK comes out
            std::this_thread::sleep_for(std::chrono::seconds(3));
            proxy.stall(false);
        }
        std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    REQUIRE(wait_for([&] { return db.outbox_stats().pending == 0; }, 60));
    const std::vector<std::string> expected = expected_ids("r4", scans);
    REQUIRE(wait_for([&] { return arrivals(sub).first_seen.size() >= expected.size(); }, 30));
    const Arrivals a = arrivals(sub);
    CHECK(a.first_seen == expected);
    // The first connection, one after each of four drops, one after the stall.
    CHECK(proxy.connections_made() >= 6);
    CHECK(pub.stats().connections >= 6);
}

TEST_CASE("mqtt link: the retained status says online, offline on a clean stop, and the will says it on a crash",
          "[broker]") {
    testing::TempDir dir("mqtt-status");
    MosquittoBroker broker;
    storage::GrowthDb db = storage::GrowthDb::open(dir / "growth.db");
    app::MqttConfig mqtt = testing::room_mqtt("r5", broker.port());
    mqtt.discovery = true;
    testing::store_room_scan(db, mqtt, 1);
    const auto last_status = [&](const Subscriber& sub) {
        json last;
        for (const auto& m : sub.messages())
            if (m.topic == "capwatch/r5/status")
                last = json::parse(m.payload);
        return last;
    };
    {
        app::mqtt::OutboxPublisher pub(mqtt, dir / "growth.db", "9.9.9");
        app::mqtt::StatusInputs in;
        pub.set_status(app::mqtt::status_payload(db, mqtt, in, "2025-03-18T08:00:00Z").dump());
        REQUIRE(wait_for([&] { return pub.stats().connected && db.outbox_stats().pending == 0; }, 20));
        // A newcomer gets the retained status and the discovery configs at once.
        Subscriber late(broker.port(), "#", "late-1");
        REQUIRE(wait_for([&] { return last_status(late).value("state", "") == "online"; }, 10));
        CHECK(last_status(late)["caps_on_bed"] == 5);
        size_t discovery = 0;
        for (const auto& m : late.messages())
            if (m.topic.starts_with("homeassistant/")) {
                ++discovery;
                CHECK(json::parse(m.payload)["device"]["sw_version"] == "9.9.9");
            }
        CHECK(discovery == 6);
    }
    {
        Subscriber after(broker.port(), "capwatch/r5/status", "late-2");
        REQUIRE(wait_for([&] { return !last_status(after).is_null(); }, 10));
        CHECK(last_status(after)["state"] == "offline"); // said before the clean DISCONNECT
    }
    // A crash: the connection goes without DISCONNECT, and the broker
    // publishes the will in the room's name.
    {
        auto conn = app::mqtt::Connection::open(app::mqtt::room_client_options(mqtt), 10);
        conn->publish("capwatch/r5/status", R"({"v":1,"room":"r5","type":"status","state":"online"})", 1, true);
        for (int i = 0; i < 10; ++i)
            conn->poll(20);
        Subscriber watch(broker.port(), "capwatch/r5/status", "late-3");
        REQUIRE(wait_for([&] { return last_status(watch).value("state", "") == "online"; }, 10));
        conn.reset();
        REQUIRE(wait_for([&] { return last_status(watch).value("state", "") == "offline"; }, 10));
    }
}

TEST_CASE("mqtt link: TLS with the farm's CA, a client certificate, and a password", "[broker][tls]") {
    testing::TempDir pki("mqtt-pki");
    const std::string d = pki.path().string();
    // A throwaway CA, a broker certificate for localhost, a room's client
    // certificate, and a second CA the broker's certificate is not from.
    const std::string make =
        "set -e; cd " + d + "; exec >openssl.log 2>&1;"
        "openssl req -x509 -newkey rsa:2048 -nodes -keyout ca.key -out ca.crt -days 2 -subj /CN=capwatch-test-ca;"
        "openssl req -x509 -newkey rsa:2048 -nodes -keyout other.key -out other.crt -days 2 -subj /CN=other-ca;"
        "openssl req -newkey rsa:2048 -nodes -keyout server.key -out server.csr -subj /CN=localhost;"
        "printf 'subjectAltName=DNS:localhost,IP:127.0.0.1\\n' > san.ext;"
        "openssl x509 -req -in server.csr -CA ca.crt -CAkey ca.key -CAcreateserial -out server.crt -days 2 -extfile san.ext;"
        "openssl req -newkey rsa:2048 -nodes -keyout room.key -out room.csr -subj /CN=room-6;"
        "openssl x509 -req -in room.csr -CA ca.crt -CAkey ca.key -CAcreateserial -out room.crt -days 2;"
        "mosquitto_passwd -c -b passwd room-6 s3cret;"
        "chmod 644 *.key passwd";
    REQUIRE(run(make) == 0);
    const std::string tls = "cafile " + d + "/ca.crt\ncertfile " + d + "/server.crt\nkeyfile " + d + "/server.key\n";

    app::MqttConfig mqtt = testing::room_mqtt("r6", 0);
    mqtt.host = "localhost";
    mqtt.ca_file = d + "/ca.crt";
    const auto try_connect = [&](const app::MqttConfig& m) -> std::string {
        try {
            auto c = app::mqtt::Connection::open(app::mqtt::room_client_options(m), 10);
            c->close();
            return "connected";
        } catch (const app::mqtt::MqttError& e) {
            return e.what();
        }
    };
    SECTION("a client certificate") {
        MosquittoBroker broker(tls + "require_certificate true\nuse_identity_as_username true\n");
        mqtt.port = broker.port();
        CHECK_THAT(try_connect(mqtt), !Catch::Matchers::Equals("connected")); // no certificate
        mqtt.cert_file = d + "/room.crt";
        mqtt.key_file = d + "/room.key";
        CHECK(try_connect(mqtt) == "connected");
        app::MqttConfig wrong_ca = mqtt;
        wrong_ca.ca_file = d + "/other.crt"; // the broker's certificate is not from this CA
        CHECK_THAT(try_connect(wrong_ca), Catch::Matchers::Contains("localhost:" + std::to_string(broker.port())));
        CHECK(try_connect(wrong_ca) != "connected");

        // Messages go through TLS as through plain TCP.
        testing::TempDir dir("mqtt-tls");
        storage::GrowthDb db = storage::GrowthDb::open(dir / "growth.db");
        app::mqtt::ClientOptions sub_tls;
        sub_tls.host = "localhost";
        sub_tls.ca_file = mqtt.ca_file;
        sub_tls.cert_file = mqtt.cert_file;
        sub_tls.key_file = mqtt.key_file;
        Subscriber sub(broker.port(), "capwatch/r6/+", "tls-sub", sub_tls);
        app::mqtt::OutboxPublisher pub(mqtt, dir / "growth.db", "test");
        for (int n = 1; n <= 3; ++n)
            testing::store_room_scan(db, mqtt, n, 5, true);
        pub.wake();
        const auto expected = expected_ids("r6", 3);
        REQUIRE(wait_for([&] { return arrivals(sub).first_seen.size() >= expected.size(); }, 30));
        CHECK(arrivals(sub).first_seen == expected);
    }
    SECTION("a username and a password from a file") {
        MosquittoBroker broker(tls + "allow_anonymous false\npassword_file " + d + "/passwd\n");
        mqtt.port = broker.port();
        mqtt.username = "room-6";
        std::ofstream(pki / "password") << "wrong\n";
        mqtt.password_file = (pki / "password").string();
        CHECK_THAT(try_connect(mqtt), Catch::Matchers::Contains("not authorised") || Catch::Matchers::Contains("refused"));
        std::ofstream(pki / "password") << "s3cret\n";
        CHECK(try_connect(mqtt) == "connected");
        mqtt.password_file = (pki / "nosuch").string();
        CHECK_THROWS_WITH(app::mqtt::room_client_options(mqtt), Catch::Matchers::Contains("nosuch"));
    }
}
