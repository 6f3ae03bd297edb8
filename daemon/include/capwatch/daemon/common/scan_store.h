#pragma once
// A processed scan into the growth database and its export, the same way
// for `capwatch replay` and for the daemon.

#include "capwatch/daemon/common/config.h"
#include "capwatch/daemon/common/process_scan.h"
#include "capwatch/pipeline/track.h"
#include "capwatch/storage/growth_db.h"

#include <filesystem>
#include <optional>
#include <string>

namespace capwatch::app {

// FNV-1a of the settings that change what the pipeline finds.
std::string config_hash(const Config& config);

// A tracker that carries on from the database's open mushrooms.
pipeline::Tracker restored_tracker(const storage::GrowthDb& db, const pipeline::TrackConfig& config);

// Stores the scan row, its observations, events and mushroom states in one
// transaction, inside the writing of its export under `export_root` (see
// write_scan_export). The status is ok, or partial with `reason` (and the
// pipeline's warnings). An empty `export_root` stores the rows alone (a
// disk short of space keeps the growth data and gives up the pictures).
// Returns the number of caps stored.
size_t store_processed_scan(storage::GrowthDb& db, const storage::ScanInfo& info, const ProcessedScan& p,
                            const Config& config, const std::filesystem::path& export_root,
                            const std::string& capture_reason = {},
                            std::optional<bool> clock_synced = std::nullopt);

// A scan whose capture failed: its row with the reason, nothing else.
void store_failed_scan(storage::GrowthDb& db, const storage::ScanInfo& info, const std::string& finished_at,
                       const std::string& reason, const Config& config,
                       std::optional<bool> clock_synced = std::nullopt);

} // namespace capwatch::app
