#pragma once
// capwatchd's work: the boot self-test, then one scan per slot. A scan is
// capture (capture.h) -> stitch -> segment -> track -> store (one
// transaction) -> export. A device failure stores the scan as failed with
// the reason and the daemon carries on; after `reinit_after_failures`
// failures in a row the drivers are built and initialised again.

#include "capwatch/daemon/capture.h"
#include "capwatch/daemon/config.h"
#include "capwatch/daemon/hardware.h"
#include "capwatch/daemon/notify.h"
#include "capwatch/pipeline/track.h"
#include "capwatch/storage/growth_db.h"

#include <atomic>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

namespace capwatch::app {

// Free bytes on the file system of `dir`; -1 when it cannot be read.
double free_bytes(const std::filesystem::path& dir);

struct SelfTestResult {
    bool ok = true;
    std::vector<std::string> passed, failed; // one line per check
    std::string summary() const;
};

struct ScanSummary {
    std::string scan_id, status, reason;
    size_t frames = 0, caps = 0, events = 0;
    double capture_s = 0, stitch_ms = 0, segment_ms = 0, track_ms = 0, store_ms = 0;
    std::string line() const; // the one log line per scan
};

class ScanDaemon {
public:
    // Opens (creating, migrating) the database and builds the drivers.
    // Throws on a config the drivers refuse (unknown backend, missing GPIO).
    ScanDaemon(Config config, Notifier& notifier, const std::atomic<bool>& stop_requested);
    ~ScanDaemon();

    SelfTestResult self_test();
    // Scans now for the slot at `slot_s` (wall seconds).
    ScanSummary scan(double slot_s);
    void record_gap(double slot_s, const std::string& reason);
    // A new config (SIGHUP): the drivers are rebuilt with it.
    void reconfigure(Config config);
    const Config& config() const { return m_config; }
    storage::GrowthDb& db() { return m_db; }

private:
    void rebuild_drivers();

    Config m_config;
    Notifier& m_notify;
    const std::atomic<bool>& m_stop;
    storage::GrowthDb m_db;
    std::unique_ptr<Hardware> m_hw;
    pipeline::Tracker m_tracker;
    int m_failures_in_a_row = 0;
    double m_first_slot_s = -1;
};

} // namespace capwatch::app
