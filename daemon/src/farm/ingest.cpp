#include "capwatch/daemon/farm/ingest.h"

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <chrono>
#include <deque>
#include <optional>
#include <thread>
#include <utility>

namespace capwatch::app::farm {

namespace {

using nlohmann::json;
using Clock = std::chrono::steady_clock;

// Field access that names the topic and the field when one is missing or
// of the wrong type.
class Fields {
public:
    Fields(const json& j, std::string where) : m_j(j), m_where(std::move(where)) {}
    std::string text(const char* key) const { return get(key).is_string() ? get(key).get<std::string>() : bad(key, "text"); }
    std::string text_or_empty(const char* key) const {
        return m_j.contains(key) && m_j[key].is_string() ? m_j[key].get<std::string>() : std::string();
    }
    double number(const char* key) const {
        if (!get(key).is_number())
            bad(key, "a number");
        return get(key).get<double>();
    }
    int integer(const char* key) const {
        if (!get(key).is_number_integer())
            bad(key, "an integer");
        return get(key).get<int>();
    }
    bool boolean(const char* key) const {
        if (!get(key).is_boolean())
            bad(key, "true or false");
        return get(key).get<bool>();
    }
    const json& get(const char* key) const {
        if (!m_j.is_object() || !m_j.contains(key))
            throw std::runtime_error(m_where + ": missing field '" + key + "'");
        return m_j[key];
    }
    Fields sub(const char* key) const { return Fields(get(key), m_where + "." + key); }
    [[noreturn]] std::string bad(const char* key, const char* expected) const {
        throw std::runtime_error(m_where + ": field '" + key + "' should be " + expected + ", got " + get(key).dump());
    }

private:
    const json& m_j;
    std::string m_where;
};

storage::FarmCap cap_of(const Fields& f) {
    storage::FarmCap k;
    k.id = f.integer("id");
    k.state = f.text("state");
    k.x_mm = f.number("x_mm");
    k.y_mm = f.number("y_mm");
    k.diameter_mm = f.number("diameter_mm");
    k.height_mm = f.number("height_mm");
    return k;
}

} // namespace

Message parse_message(const std::string& topic_prefix, const std::string& topic, std::string_view payload) {
    // <prefix>/<room>/<leaf>
    const std::string head = topic_prefix + "/";
    if (!topic.starts_with(head))
        return Ignored{"not under " + head};
    const std::string rest = topic.substr(head.size());
    const size_t slash = rest.find('/');
    if (slash == std::string::npos || rest.find('/', slash + 1) != std::string::npos)
        return Ignored{"not <prefix>/<room>/<leaf>"};
    const std::string room = rest.substr(0, slash), leaf = rest.substr(slash + 1);
    const json j = json::parse(payload, nullptr, false);
    if (j.is_discarded())
        throw std::runtime_error(topic + ": not JSON (" + std::to_string(payload.size()) + " bytes)");
    const Fields f(j, topic);
    const int v = f.integer("v");
    if (v != 1)
        throw std::runtime_error(topic + ": payload version " + std::to_string(v) + ", this capwatch reads 1");
    if (f.text("room") != room)
        throw std::runtime_error(topic + ": field 'room' says '" + f.text("room") + "', the topic '" + room + "'");
    if (leaf == "status" && f.text("state") == "offline")
        return Offline{room};
    const std::string msg_id = f.text("msg_id");
    if (leaf == "scan") {
        storage::FarmScan s;
        s.room = room;
        s.msg_id = msg_id;
        s.scan_id = f.text("scan_id");
        s.started_at = f.text("started_at");
        s.status = f.text("status");
        s.reason = f.text("reason");
        s.frames = f.integer("frames");
        const json& caps = f.get("caps");
        if (!caps.is_array())
            f.bad("caps", "a list");
        for (size_t i = 0; i < caps.size(); ++i) {
            const Fields c(caps[i], topic + ".caps[" + std::to_string(i) + "]");
            storage::FarmCap k = cap_of(c);
            k.seen = c.boolean("seen");
            k.growth_mm_per_h = c.number("growth_mm_per_h");
            if (!c.get("hours_to_ready").is_null())
                k.hours_to_ready = c.number("hours_to_ready");
            s.caps.push_back(std::move(k));
        }
        return s;
    }
    if (leaf == "event") {
        storage::FarmEvent e;
        e.room = room;
        e.msg_id = msg_id;
        e.scan_id = f.text("scan_id");
        e.at = f.text("at");
        e.kind = f.text("event");
        const Fields m = f.sub("mushroom");
        e.mushroom_id = m.integer("id");
        if (m.get("id").is_number() && j["mushroom"].contains("state"))
            e.mushroom = cap_of(m);
        return e;
    }
    if (leaf == "status") {
        storage::FarmStatus s;
        s.room = room;
        s.msg_id = msg_id + "@" + f.text("at"); // one status per scan id, many per run: the time tells them apart
        s.state = f.text("state");
        s.at = f.text("at");
        s.next_scan_at = j.contains("next_scan_at") && j["next_scan_at"].is_string() ? j["next_scan_at"].get<std::string>() : "";
        s.caps_on_bed = f.integer("caps_on_bed");
        s.ready_now = f.integer("ready_now");
        const Fields rig = f.sub("rig");
        s.rig_ok = rig.boolean("ok");
        s.rig_problem = rig.text_or_empty("problem");
        if (j.contains("last_scan") && j["last_scan"].is_object()) {
            const Fields last = f.sub("last_scan");
            s.last_scan_id = last.text("scan_id");
            s.last_scan_at = last.text("started_at");
            s.last_scan_status = last.text("status");
        }
        return s;
    }
    if (leaf == "harvest") {
        storage::FarmHarvest h;
        h.room = room;
        h.msg_id = msg_id;
        h.scan_id = f.text("scan_id");
        h.at = f.text("at");
        const json& ready = f.get("ready");
        if (!ready.is_array())
            f.bad("ready", "a list");
        for (size_t i = 0; i < ready.size(); ++i)
            h.ready_ids.push_back(Fields(ready[i], topic + ".ready[" + std::to_string(i) + "]").integer("id"));
        return h;
    }
    return Ignored{"unknown leaf '" + leaf + "'"};
}

bool store_message(storage::FarmDb& db, const Message& m) {
    return std::visit(
        [&db](const auto& x) -> bool {
            using T = std::decay_t<decltype(x)>;
            if constexpr (std::is_same_v<T, Offline>) {
                db.room_offline(x.room);
                return true;
            } else if constexpr (std::is_same_v<T, Ignored>) {
                return false;
            } else {
                return db.ingest(x);
            }
        },
        m);
}

IngestStats run_ingest(const IngestOptions& options, const std::atomic<bool>& stop,
                       const std::function<void(const IngestStats&)>& progress) {
    IngestStats st;
    mqtt::ClientOptions broker = options.broker;
    if (broker.client_id.empty())
        broker.client_id = "capwatch-farm";
    broker.clean_session = false; // the broker queues what arrives while we are away
    const auto started = Clock::now();
    auto last_message = Clock::now();
    const auto done = [&] {
        if (stop)
            return true;
        const double up_s = std::chrono::duration<double>(Clock::now() - started).count();
        if (options.run_for_s > 0 && up_s > options.run_for_s)
            return true;
        return options.idle_exit_s > 0 &&
               std::chrono::duration<double>(Clock::now() - last_message).count() > options.idle_exit_s;
    };
    std::optional<storage::FarmDb> db;
    std::deque<std::pair<std::string, std::string>> pending; // received, not yet written
    double backoff_s = 0.5;
    std::string last_error;
    while (!done()) {
        try {
            if (!db)
                db.emplace(storage::FarmDb::open(options.conninfo));
            auto conn = mqtt::Connection::open(broker, 10.0, [&] { return !stop.load(); });
            conn->on_message([&](const std::string& topic, std::string_view payload) {
                pending.emplace_back(topic, std::string(payload));
                ++st.received;
                last_message = Clock::now();
            });
            conn->subscribe(options.topic_prefix + "/+/+", 1);
            spdlog::info("farm: subscribed to {}/+/+ on {}", options.topic_prefix, conn->broker());
            last_error.clear();
            backoff_s = 0.5;
            while (!done()) {
                if (!pending.empty()) {
                    db->begin();
                    long fresh = 0, dup = 0, bad = 0;
                    for (const auto& [topic, payload] : pending) {
                        try {
                            const Message m = parse_message(options.topic_prefix, topic, payload);
                            (store_message(*db, m) ? fresh : dup) += !std::holds_alternative<Ignored>(m);
                        } catch (const storage::FarmDbError&) {
                            throw;
                        } catch (const std::exception& e) {
                            ++bad;
                            spdlog::warn("farm: message rejected: {}", e.what());
                        }
                    }
                    db->commit();
                    pending.clear();
                    st.stored += fresh;
                    st.duplicates += dup;
                    st.rejected += bad;
                    if (progress)
                        progress(st);
                }
                if (!conn->poll(100))
                    throw mqtt::MqttError("mqtt broker " + conn->broker() + ": " + conn->error());
            }
            conn->close();
        } catch (const std::exception& e) {
            // A failed write leaves the batch pending; the connection to
            // PostgreSQL is made again, and the batch written then.
            if (dynamic_cast<const storage::FarmDbError*>(&e))
                db.reset();
            ++st.retries;
            if (e.what() != last_error)
                spdlog::warn("farm: {} (retrying)", e.what());
            last_error = e.what();
            const auto until = Clock::now() + std::chrono::duration<double>(backoff_s);
            while (!stop && Clock::now() < until)
                std::this_thread::sleep_for(std::chrono::milliseconds(50));
            backoff_s = std::min(backoff_s * 2.0, 10.0);
        }
    }
    return st;
}

} // namespace capwatch::app::farm
