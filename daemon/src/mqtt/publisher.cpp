#include "capwatch/daemon/mqtt/publisher.h"

#include "capwatch/daemon/mqtt/messages.h"
#include "capwatch/storage/growth_db.h"
#include "capwatch/storage/yaml_fields.h"

#include <spdlog/spdlog.h>

#include <chrono>
#include <deque>
#include <optional>

namespace capwatch::app::mqtt {

namespace {

using Clock = std::chrono::steady_clock;

std::string trimmed(std::string s) {
    while (!s.empty() && (s.back() == '\n' || s.back() == '\r' || s.back() == ' '))
        s.pop_back();
    return s;
}

} // namespace

ClientOptions room_client_options(const MqttConfig& mqtt) {
    ClientOptions o;
    o.host = mqtt.host;
    o.port = mqtt.port;
    o.client_id = mqtt.effective_client_id("capwatch-" + mqtt.room);
    o.clean_session = true; // the outbox, not the broker, holds what is unsent
    o.username = mqtt.username;
    if (!mqtt.password_file.empty())
        o.password = trimmed(storage::read_text_file(mqtt.password_file));
    o.ca_file = mqtt.ca_file;
    o.cert_file = mqtt.cert_file;
    o.key_file = mqtt.key_file;
    o.keepalive_s = mqtt.keepalive_s;
    o.will = Will{mqtt.topic("status"), offline_payload(mqtt), 1, true};
    return o;
}

OutboxPublisher::OutboxPublisher(MqttConfig mqtt, std::filesystem::path db_file, std::string version)
    : m_mqtt(std::move(mqtt)), m_db_file(std::move(db_file)), m_version(std::move(version)),
      m_options(room_client_options(m_mqtt)), m_thread([this] { run(); }) {}

OutboxPublisher::~OutboxPublisher() {
    m_stop = true;
    m_cv.notify_all();
    m_thread.join();
}

void OutboxPublisher::wake() { m_dirty = true; }

void OutboxPublisher::set_status(std::string payload) {
    const std::lock_guard lock(m_mutex);
    m_status = std::move(payload);
    m_status_changed = true;
}

LinkStats OutboxPublisher::stats() const {
    const std::lock_guard lock(m_mutex);
    return m_stats;
}

void OutboxPublisher::run() {
    std::optional<storage::GrowthDb> db;
    double backoff_s = 0.5;
    std::string last_logged;
    while (!m_stop) {
        try {
            if (!db)
                db.emplace(storage::GrowthDb::open(m_db_file));
            auto conn = Connection::open(m_options, 10.0, [this] { return !m_stop.load(); });
            {
                const std::lock_guard lock(m_mutex);
                m_stats.connected = true;
                ++m_stats.connections;
                m_stats.last_error.clear();
                m_status_changed = !m_status.empty();
            }
            spdlog::info("mqtt: connected to {} as {}", conn->broker(), m_options.client_id);
            last_logged.clear();
            backoff_s = 0.5;
            m_dirty = true;
            if (m_mqtt.discovery)
                for (const Discovery& d : discovery_configs(m_mqtt, m_version))
                    conn->publish(d.topic, d.payload.dump(), 1, true);

            // In flight: packet id and outbox seq, oldest first.
            struct Sent {
                int mid;
                int64_t seq;
                Clock::time_point at;
            };
            std::deque<Sent> inflight;
            int64_t last_seq = 0; // the highest seq handed to this connection
            const auto ack_timeout = std::chrono::duration<double>(m_mqtt.ack_timeout_s);
            // On stop, what is queued still leaves, for a few seconds.
            std::optional<Clock::time_point> drain_until;
            while (true) {
                if (m_stop) {
                    if (!drain_until) {
                        drain_until = Clock::now() + std::chrono::seconds(5);
                        m_dirty = true;
                    }
                    if ((inflight.empty() && !m_dirty) || Clock::now() > *drain_until)
                        break;
                }
                std::string status;
                {
                    const std::lock_guard lock(m_mutex);
                    if (m_status_changed) {
                        status = m_status;
                        m_status_changed = false;
                    }
                }
                if (!status.empty())
                    conn->publish(m_mqtt.topic("status"), status, 1, true);
                if (static_cast<int>(inflight.size()) < m_mqtt.inflight && m_dirty.exchange(false)) {
                    const auto rows = db->outbox_after(last_seq, m_mqtt.inflight - static_cast<int>(inflight.size()));
                    for (const storage::OutboxMessage& m : rows) {
                        inflight.push_back({conn->publish(m.topic, m.payload, m.qos, m.retain), m.seq, Clock::now()});
                        last_seq = m.seq;
                    }
                    const std::lock_guard lock(m_mutex);
                    m_stats.published += static_cast<long long>(rows.size());
                    if (!rows.empty())
                        m_dirty = true; // there may be more behind them
                }
                if (!conn->poll(100))
                    break;
                std::vector<int64_t> done;
                for (const int mid : conn->take_acked())
                    for (auto it = inflight.begin(); it != inflight.end(); ++it)
                        if (it->mid == mid) {
                            done.push_back(it->seq);
                            inflight.erase(it);
                            break;
                        }
                if (!done.empty()) {
                    db->outbox_delete(done);
                    m_dirty = true;
                    const std::lock_guard lock(m_mutex);
                    m_stats.acked += static_cast<long long>(done.size());
                }
                if (!inflight.empty() && Clock::now() - inflight.front().at > ack_timeout) {
                    spdlog::warn("mqtt: no PUBACK from {} for {:.0f} s; the connection is taken for stalled",
                                 conn->broker(), ack_timeout.count());
                    break;
                }
            }
            if (m_stop && conn->connected()) {
                // A clean goodbye: offline, retained, then DISCONNECT (no will).
                conn->publish(m_mqtt.topic("status"), offline_payload(m_mqtt), 1, true);
                for (int i = 0; i < 20 && conn->poll(50) && conn->take_acked().empty(); ++i) {
                }
                conn->close();
            } else if (!m_stop) {
                spdlog::warn("mqtt: {}: {}; {} message(s) in flight are sent again on reconnect", conn->broker(),
                             conn->error().empty() ? "connection closed" : conn->error(), inflight.size());
            }
        } catch (const std::exception& e) {
            const std::string text = e.what();
            if (text != last_logged)
                spdlog::warn("mqtt: {} (retrying, up to every {:.0f} s)", text, m_mqtt.reconnect_max_s);
            last_logged = text;
            const std::lock_guard lock(m_mutex);
            m_stats.last_error = text;
        }
        {
            const std::lock_guard lock(m_mutex);
            m_stats.connected = false;
        }
        std::unique_lock lock(m_mutex);
        m_cv.wait_for(lock, std::chrono::duration<double>(backoff_s), [this] { return m_stop.load(); });
        backoff_s = std::min(backoff_s * 2.0, m_mqtt.reconnect_max_s);
    }
}

} // namespace capwatch::app::mqtt
