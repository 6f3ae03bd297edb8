#pragma once
// `capwatch farm ingest`: every room's MQTT messages into the farm's
// PostgreSQL (storage/farm_db.h).
//
// The ingester holds a persistent session (clean_session off, a fixed client
// id), so the broker queues QoS 1 messages while it is away. Messages that
// arrive together are written in one transaction; when PostgreSQL fails,
// the batch stays in memory and is written again once it is back.

#include "capwatch/daemon/mqtt/client.h"
#include "capwatch/storage/farm_db.h"

#include <atomic>
#include <functional>
#include <string>
#include <string_view>
#include <variant>

namespace capwatch::app::farm {

struct Offline {
    std::string room;
};
struct Ignored {
    std::string why;
};
using Message = std::variant<storage::FarmScan, storage::FarmEvent, storage::FarmStatus, storage::FarmHarvest, Offline,
                             Ignored>;

// One message from `<prefix>/<room>/<leaf>`. Throws std::runtime_error
// naming the topic and the field that is wrong.
Message parse_message(const std::string& topic_prefix, const std::string& topic, std::string_view payload);

// Writes one parsed message; true when it was new (an offline will always
// is; an ignored message never).
bool store_message(storage::FarmDb& db, const Message& message);

struct IngestOptions {
    mqtt::ClientOptions broker;       // client_id and clean_session are set by the ingester
    std::string topic_prefix = "capwatch";
    std::string conninfo;             // libpq; empty: the PG* environment
    double run_for_s = 0;             // 0: until stopped
    double idle_exit_s = 0;           // > 0: stop once nothing arrived for this long
};

struct IngestStats {
    long received = 0, stored = 0, duplicates = 0, rejected = 0, retries = 0;
};

IngestStats run_ingest(const IngestOptions& options, const std::atomic<bool>& stop,
                       const std::function<void(const IngestStats&)>& progress = {});

} // namespace capwatch::app::farm
