#pragma once
// What a room says over MQTT: the topic tree and the versioned JSON payloads
// (daemon/README.md, "MQTT", documents each field). Pure functions of the
// growth database and the config; the client (client.h) only carries them.
//
//   <prefix>/<room>/status    retained: online/offline (the last will), the last
//                             scan, the next slot, the self-test, the rig's health
//   <prefix>/<room>/scan      one summary per stored scan, every cap on the bed
//   <prefix>/<room>/harvest   retained: the ready list in rail order
//   <prefix>/<room>/event     appeared, ready, harvested, lost, refound: one each
//
// Every payload carries "v" (kPayloadVersion) and a message id, room/scan_id/seq,
// unique per message and the same each time the message is sent again.

#include "capwatch/daemon/common/config.h"
#include "capwatch/daemon/common/growth.h"
#include "capwatch/storage/growth_db.h"

#include <nlohmann/json.hpp>

#include <map>
#include <string>
#include <vector>

namespace capwatch::app::mqtt {

using Json = nlohmann::ordered_json;

inline constexpr int kPayloadVersion = 1;

std::string message_id(const std::string& room, const std::string& scan_id, int seq);

// The scan's outbox messages, built inside its store transaction: its
// summary (seq 1), the harvest list when the scan succeeded (seq 2), and its
// events (seq 3 on). `states_before` holds the open mushrooms' states before
// this scan, so a cap that crossed into ready makes a "ready" event.
std::vector<storage::OutboxMessage> scan_messages(const storage::GrowthDb& db, const MqttConfig& mqtt,
                                                  const storage::ScanRecord& scan,
                                                  const std::vector<storage::EventRecord>& events,
                                                  const std::map<int, std::string>& states_before,
                                                  const ReadinessRule& rule = {});

// What the status topic says besides the database's figures.
struct StatusInputs {
    std::string next_scan_at;          // ISO 8601 UTC; empty when none is planned
    bool self_test_ok = true;
    std::vector<std::string> self_test_failed;
    int failures_in_a_row = 0;         // failed scans since the last good one
    storage::OutboxStats outbox;
};

Json status_payload(const storage::GrowthDb& db, const MqttConfig& mqtt, const StatusInputs& in,
                    const std::string& now_utc, const ReadinessRule& rule = {});
// The last will: what the broker says when the connection dies.
std::string offline_payload(const MqttConfig& mqtt);

struct Discovery {
    std::string topic;   // <discovery_prefix>/<component>/capwatch_<room>/<object>/config
    Json payload;
};
// Home Assistant MQTT discovery: five sensors and the rig's health, all read
// from the retained status topic.
std::vector<Discovery> discovery_configs(const MqttConfig& mqtt, const std::string& version);

} // namespace capwatch::app::mqtt
