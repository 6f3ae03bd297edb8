#pragma once
// The room's MQTT link: a thread that drains the growth database's outbox
// to the broker in order, deleting each message only on its PUBACK, and
// keeps the retained status and the Home Assistant discovery configs there.
//
// Delivery is at least once: a connection that drops with messages in
// flight sends them again, in order, on the next one. Consumers drop
// duplicates by msg_id. The connection is made again with a doubling
// back-off; a connection whose oldest message waits longer than
// mqtt.ack_timeout_s for its PUBACK is taken for stalled and closed.

#include "capwatch/daemon/common/config.h"
#include "capwatch/daemon/mqtt/client.h"

#include <atomic>
#include <condition_variable>
#include <filesystem>
#include <mutex>
#include <string>
#include <thread>

namespace capwatch::app::mqtt {

// The client options of a room's config: TLS, credentials (the password
// read from password_file), the last will. Throws std::runtime_error naming
// a password file that cannot be read.
ClientOptions room_client_options(const MqttConfig& mqtt);

struct LinkStats {
    bool connected = false;
    long long connections = 0;  // made since start
    long long published = 0;    // outbox messages handed to the broker (resends counted)
    long long acked = 0;
    std::string last_error;
};

class OutboxPublisher {
public:
    // Opens its own connection to the database at `db_file` and starts.
    OutboxPublisher(MqttConfig mqtt, std::filesystem::path db_file, std::string version);
    // Says offline (retained), disconnects cleanly and joins.
    ~OutboxPublisher();
    OutboxPublisher(const OutboxPublisher&) = delete;
    OutboxPublisher& operator=(const OutboxPublisher&) = delete;

    // New messages are in the outbox.
    void wake();
    // The retained status payload, sent now if connected, else on connect.
    void set_status(std::string payload);
    LinkStats stats() const;

private:
    void run();

    const MqttConfig m_mqtt;
    const std::filesystem::path m_db_file;
    const std::string m_version;
    const ClientOptions m_options;
    std::atomic<bool> m_stop{false};
    std::atomic<bool> m_dirty{true};
    mutable std::mutex m_mutex;
    std::condition_variable m_cv;
    std::string m_status;          // under m_mutex
    bool m_status_changed = false; // under m_mutex
    LinkStats m_stats;             // under m_mutex
    std::thread m_thread;          // last: started once the rest exists
};

} // namespace capwatch::app::mqtt
