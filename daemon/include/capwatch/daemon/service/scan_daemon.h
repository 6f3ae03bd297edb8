#pragma once
// capwatchd's work: the boot self-test, then one scan per slot. A scan is
// capture (capture.h) on the caller's thread, then stitch -> segment ->
// track -> store (one transaction) -> export on a processing thread of
// lower priority (ordered_worker.h), so a slow step never holds up the rail.
// Every database write goes through that thread, in order. A device failure
// stores the scan as failed with the reason and the daemon carries on;
// after `reinit_after_failures` failures in a row the drivers are built and
// initialised again.

#include "capwatch/daemon/service/capture.h"
#include "capwatch/daemon/common/config.h"
#include "capwatch/daemon/common/hardware.h"
#include "capwatch/daemon/mqtt/publisher.h"
#include "capwatch/daemon/service/notify.h"
#include "capwatch/daemon/service/ordered_worker.h"
#include "capwatch/pipeline/stitch.h"
#include "capwatch/pipeline/track.h"
#include "capwatch/storage/capture_set.h"
#include "capwatch/storage/growth_db.h"
#include "capwatch/storage/retention.h"

#include <atomic>
#include <functional>
#include <filesystem>
#include <memory>
#include <mutex>
#include <optional>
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

// What the daemon is doing now, for /api/v1/status: the capture's step and
// the processing thread's; empty when idle.
struct Activity {
    std::string capture, processing;
};

// What the scan loop learns at once: the capture's outcome.
struct CaptureReport {
    std::string scan_id, status, reason; // status: ok | partial | failed
    size_t frames = 0;
    double capture_s = 0;
    double queue_wait_s = 0; // how long the loop waited for room in the processing queue
};

// A scan once processed and stored (or stored as failed).
struct ScanSummary {
    std::string scan_id, status, reason;
    // The stage a scan failed in after capture ("processing", "store"); empty
    // when it did not fail there. The line then reports only the stages that ran.
    std::string failed_stage;
    size_t frames = 0, caps = 0, events = 0;
    double capture_s = 0, stitch_ms = 0, segment_ms = 0, track_ms = 0, store_ms = 0;
    std::string line() const; // the one log line per scan
};

class ScanDaemon {
public:
    // Called on the processing thread once a scan is stored.
    using ScanDone = std::function<void(const ScanSummary&)>;

    // Opens (creating, migrating) the database and builds the drivers.
    // Throws on a config the drivers refuse (unknown backend, missing GPIO).
    ScanDaemon(Config config, Notifier& notifier, const std::atomic<bool>& stop_requested, ScanDone on_done = {});
    ~ScanDaemon(); // processes and stores what was captured, then closes

    SelfTestResult self_test();
    // Captures the slot at `slot_s` (wall seconds) now and queues its
    // processing; returns when the rail is parked and the lights are off.
    CaptureReport scan(double slot_s);
    void record_gap(double slot_s, const std::string& reason);
    // Waits until every captured scan is stored.
    void drain();
    // A sign of life for the database, at most every kAliveEvery_s and
    // only while processing is idle (it never waits for the queue), so a
    // killed daemon's downtime starts where it was last seen.
    void heartbeat();
    // A clean stop, after drain(): the next start's gap begins here.
    void end_run();
    // A watchdog ping, held back while processing is stuck: a scan that
    // takes longer than two intervals (at least a minute) to process.
    void watchdog();
    // A new config (SIGHUP): the drivers are rebuilt with it.
    void reconfigure(Config config);
    const Config& config() const { return m_config; }
    // The next slot, for the MQTT status topic.
    void set_next_scan_at(double slot_s);
    // The MQTT link's state; empty without MQTT. (Its settings are read at
    // start: a SIGHUP does not change them.)
    std::optional<mqtt::LinkStats> mqtt_stats() const;
    Activity activity() const;
    // The processing thread's nice value.
    int processing_nice() const { return m_worker.nice_value(); }
    size_t processing_queue_capacity() const { return m_worker.capacity(); }

private:
    void rebuild_drivers();
    // On the processing thread: the run's sign of life, now.
    void mark_alive();
    // The time stamped on scans. On the simulator the bed grows
    // `bed_time_scale` times faster than real time, and the scans' times
    // follow the bed's clock from the first slot on, so histories and growth
    // rates read as on a rig; elsewhere, the wall clock. A restarted daemon's
    // bed clock carries on from the last stored scan (it ran ahead of the
    // wall clock), so stored times never run backwards, and the simulated
    // bed grows on from where it was.
    double bed_clock_s(double wall_s) const;
    bool bed_clock_scaled() const;
    // On the processing thread.
    void process(const Config& config, storage::ScanInfo info, CaptureOutcome cap, const std::string& captured_at,
                 std::optional<bool> clock_synced, ScanSummary& sum);
    // The shift that keeps this scan's times at or after the last stored
    // scan's when the clock is behind it (a backward jump, a stale clock at
    // boot): 0 when it is not. Logs the first scan of each such spell.
    double clock_shift_s(double now_bed_s);
    // Retention of the files beside the database: the budgets, then the
    // free-space floor (raw frames first, then the oldest exports).
    void apply_retention(const Config& config);
    // A scan whose store failed, recorded as failed with its frames and the
    // reason; on a full disk the reserve is given up for that row.
    void record_unstored(const Config& config, const storage::ScanInfo& info, const std::string& captured_at,
                         const std::string& reason, bool disk_full, std::optional<bool> clock_synced);
    // Raw frames (when kept), then retention.
    void keep_files(const Config& config, const storage::CaptureInfo& ci, const storage::ScanInfo& info,
                    const std::vector<storage::FrameImages>& frames);

    static constexpr double kAliveEvery_s = 30.0;
    Config m_config;
    Notifier& m_notify;
    const std::atomic<bool>& m_stop;
    storage::GrowthDb m_db;
    std::unique_ptr<Hardware> m_hw;
    pipeline::Tracker m_tracker; // the processing thread's, as is the raw writer
    std::optional<storage::CaptureSetWriter> m_raw_writer;
    ScanDone m_on_done;
    long long m_next_seq;        // the scan loop's: numbers are given at capture
    int m_failures_in_a_row = 0;
    double m_first_slot_s = -1;
    double m_bed_origin_s = 0;   // the bed clock at m_first_slot_s
    double m_bed_start_s = 0;    // the bed clock when the flush was simulator.start_h old
    std::atomic<bool> m_stall_logged{false};
    mutable std::mutex m_activity_mutex;
    Activity m_activity;
    void set_activity(std::string Activity::*which, std::string text);
    // On the processing thread: the retained status from what is stored.
    void refresh_status();
    std::unique_ptr<mqtt::OutboxPublisher> m_mqtt;
    std::mutex m_status_mutex;
    std::string m_next_scan_at;           // under m_status_mutex
    SelfTestResult m_self_test;           // under m_status_mutex
    int m_stored_failures_in_a_row = 0;   // the processing thread's
    std::atomic<int> m_scans_in_flight{0}; // captured, not yet stored
    storage::DiskReserve m_reserve;        // the processing thread's after start
    int64_t m_run_id = 0;
    double m_last_started_s = -1e18;       // the scan loop's: the latest stored (or queued) scan start
    bool m_clock_behind = false;           // the scan loop's: inside a spell of clock_shift_s
    std::optional<bool> m_clock_synced;    // the scan loop's: as the last scan found it
    pipeline::RigSolve m_last_rig;         // the processing worker's: the last solved rig, for the gate
    double m_alive_marked_s = 0;           // steady clock, the scan loop's
    OrderedWorker m_worker;      // last: stops (running what is queued) before the rest goes
};

} // namespace capwatch::app
