#include "capwatch/daemon/service/scan_daemon.h"

#include "capwatch/daemon/common/clock.h"
#include "capwatch/daemon/common/convert.h"
#include "capwatch/daemon/common/process_scan.h"
#include "capwatch/daemon/common/scan_store.h"
#include "capwatch/daemon/common/time_text.h"
#include "capwatch/daemon/mqtt/messages.h"
#include "capwatch/storage/atomic_dir.h"
#include "capwatch/storage/capture_set.h"
#include "capwatch/storage/crash_point.h"
#include "capwatch/storage/retention.h"

#include <spdlog/spdlog.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>

#include <sys/statvfs.h>

namespace capwatch::app {
namespace fs = std::filesystem;

namespace {

storage::GrowthDb open_db(const Config& c) {
    std::error_code ec;
    fs::create_directories(c.storage.state_dir, ec);
    return storage::GrowthDb::open(c.storage.db_file());
}

storage::Instant now_instant() {
    const double s = wall_clock_s();
    return {s, utc_text(s)};
}

// What a killed daemon left half written beside the database: an export
// whose transaction committed is finished, anything else removed, before
// the first scan writes there.
void recover_files(const Config& c, const storage::GrowthDb& db) {
    std::error_code ec;
    const auto log = [](const std::string& what, const storage::StagingRecovery& r) {
        if (const std::string line = r.summary(); !line.empty())
            spdlog::warn("recovery: {}: {}", what, line);
    };
    if (fs::is_directory(c.storage.export_root(), ec))
        log("exports", storage::recover_staging(c.storage.export_root(), [&](const std::string& id, const fs::path& dir) {
                return storage::is_scan_id(id) && fs::is_regular_file(dir / "scan.json") && db.has_scan(id);
            }));
    // Raw frames are written after the store: an unfinished folder is only
    // removed (the scan is in the database; its raw frames were a keepsake).
    if (fs::is_directory(c.storage.raw_root() / "scans", ec))
        log("raw frames", storage::recover_staging(c.storage.raw_root() / "scans", {}));
    if (fs::is_directory(c.storage.raw_root(), ec))
        log("raw capture set", storage::recover_staging(c.storage.raw_root(), {}));
}

drivers::RailLog rail_log() {
    return [](const std::string& line) { spdlog::info("{}", line); };
}

} // namespace

namespace {

// Another process holding the database (a sqlite3 shell, a backup) gets
// three busy timeouts, 15 s, before a scan is given up.
template <class F>
void with_lock_retries(const std::string& scan_id, F&& store) {
    for (int attempt = 1;; ++attempt) {
        try {
            store();
            return;
        } catch (const storage::DbLocked& e) {
            if (attempt == 3)
                throw;
            spdlog::warn("scan {}: {}; trying again", scan_id, e.what());
        }
    }
}

} // namespace

double free_bytes(const fs::path& dir) {
    struct statvfs st {};
    if (::statvfs(dir.c_str(), &st) != 0)
        return -1;
    return static_cast<double>(st.f_bavail) * static_cast<double>(st.f_frsize);
}

std::string SelfTestResult::summary() const {
    std::string s = ok ? "self-test passed" : "self-test failed";
    const std::vector<std::string>& lines = ok ? passed : failed;
    for (size_t i = 0; i < lines.size(); ++i)
        s += (i ? "; " : ": ") + lines[i];
    return s;
}

std::string ScanSummary::line() const {
    char buf[512];
    if (failed_stage.empty()) {
        std::snprintf(buf, sizeof buf,
                      "scan %s %s: %zu frames, %zu caps, %zu events; capture %.1f s, stitch %.0f ms, segment %.0f ms, "
                      "track %.0f ms, store %.0f ms%s%s",
                      scan_id.c_str(), status.c_str(), frames, caps, events, capture_s, stitch_ms, segment_ms,
                      track_ms, store_ms, reason.empty() ? "" : "; ", reason.c_str());
        return buf;
    }
    // Failed after capture: what was captured, the stages that finished,
    // and the one that failed with its reason.
    const int n = std::snprintf(buf, sizeof buf, "scan %s failed in %s: %zu frames captured in %.1f s", scan_id.c_str(),
                                failed_stage.c_str(), frames, capture_s);
    std::string text(buf, static_cast<size_t>(std::max(0, n)));
    if (failed_stage == "store") {
        std::snprintf(buf, sizeof buf, ", stitch %.0f ms, segment %.0f ms, track %.0f ms, %zu caps", stitch_ms,
                      segment_ms, track_ms, caps);
        text += buf;
    }
    return text + "; " + reason;
}

ScanDaemon::ScanDaemon(Config config, Notifier& notifier, const std::atomic<bool>& stop_requested, ScanDone on_done)
    : m_config(std::move(config)), m_notify(notifier), m_stop(stop_requested), m_db(open_db(m_config)),
      m_hw(std::make_unique<Hardware>(m_config, rail_log())),
      m_tracker(restored_tracker(m_db, pipeline::TrackConfig{})), m_on_done(std::move(on_done)),
      m_next_seq(m_db.next_scan_number()),
      m_reserve(m_config.storage.state_dir / "reserve", static_cast<std::uintmax_t>(m_config.storage.reserve_mb * 1e6)) {
    recover_files(m_config, m_db);
    if (m_reserve.bytes() > 0 && !m_reserve.ensure(free_bytes(m_config.storage.state_dir), m_config.storage.min_free_mb * 1e6))
        spdlog::warn("storage: no room for the {:.1f} MB reserve in {}", m_config.storage.reserve_mb,
                     m_config.storage.state_dir.string());
    const storage::RunStart run = m_db.begin_run(now_instant(), CAPWATCH_VERSION);
    m_run_id = run.run_id;
    if (const auto range = m_db.scan_time_range())
        m_last_started_s = range->second;
    m_alive_marked_s = steady_clock_s();
    if (run.downtime)
        spdlog::warn("not running from {} to {} ({:.0f} s): {}", run.downtime->slot_at, run.downtime->ended_at,
                     run.downtime->ended_s - run.downtime->slot_s, run.downtime->reason);
    if (m_config.mqtt.enabled) {
        m_db.set_outbox_budget(static_cast<long long>(m_config.mqtt.outbox_max_mb * 1e6));
        m_mqtt = std::make_unique<mqtt::OutboxPublisher>(m_config.mqtt, m_config.storage.db_file(), CAPWATCH_VERSION);
    }
}

void ScanDaemon::set_next_scan_at(double slot_s) {
    {
        const std::lock_guard lock(m_status_mutex);
        m_next_scan_at = utc_text(slot_s);
    }
    // A scan queued or being processed refreshes the status once it is
    // stored, and reads this time then; a job of its own would only build
    // the same status twice, and take a place in the scans' bounded queue.
    if (m_mqtt && m_scans_in_flight.load() == 0)
        m_worker.submit([this] { refresh_status(); });
}

std::optional<mqtt::LinkStats> ScanDaemon::mqtt_stats() const {
    if (!m_mqtt)
        return std::nullopt;
    return m_mqtt->stats();
}

void ScanDaemon::refresh_status() {
    if (!m_mqtt)
        return;
    try {
        mqtt::StatusInputs in;
        {
            const std::lock_guard lock(m_status_mutex);
            in.next_scan_at = m_next_scan_at;
            in.self_test_ok = m_self_test.ok;
            in.self_test_failed = m_self_test.failed;
        }
        in.failures_in_a_row = m_stored_failures_in_a_row;
        in.outbox = m_db.outbox_stats();
        m_mqtt->set_status(mqtt::status_payload(m_db, m_config.mqtt, in, utc_text(wall_clock_s())).dump());
    } catch (const std::exception& e) {
        spdlog::warn("mqtt: status not updated: {}", e.what());
    }
}

ScanDaemon::~ScanDaemon() = default;

SelfTestResult ScanDaemon::self_test() {
    SelfTestResult r;
    auto check = [&](const std::string& name, const std::function<std::string()>& run) {
        try {
            const std::string detail = run();
            r.passed.push_back(name + (detail.empty() ? "" : " (" + detail + ")"));
        } catch (const std::exception& e) {
            r.ok = false;
            r.failed.push_back(name + ": " + e.what());
        }
        watchdog();
    };
    check("disk", [&] {
        const double bytes = free_bytes(m_config.storage.state_dir);
        if (bytes < 0)
            throw std::runtime_error(m_config.storage.state_dir.string() + ": cannot read free space");
        const double free_mb = bytes / 1e6;
        if (free_mb < m_config.storage.min_free_mb)
            throw std::runtime_error(m_config.storage.state_dir.string() + " has " + std::to_string(free_mb) +
                                     " MB free, under storage.min_free_mb");
        char b[64];
        std::snprintf(b, sizeof b, "%.0f MB free", free_mb);
        return std::string(b);
    });
    check("database", [&] {
        const std::string integrity = m_db.integrity();
        if (integrity != "ok")
            throw std::runtime_error(m_db.file().string() + ": integrity check: " + integrity);
        return m_db.file().string();
    });
    if (m_config.camera.backend == "zed")
        check("calibration file", [&] {
            if (!fs::is_regular_file(m_config.camera.calibration_file))
                throw std::runtime_error(m_config.camera.calibration_file + " is missing");
            return m_config.camera.calibration_file;
        });
    check("light", [&] { return m_hw->light().describe(); });
    check("rail", [&] {
        m_hw->rail().init();
        const drivers::RailStatus s = m_hw->rail().status();
        char b[128];
        std::snprintf(b, sizeof b, "%s, %s at %.1f mm", m_hw->rail().describe().c_str(), s.state.c_str(), s.position_mm);
        return std::string(b);
    });
    check("camera", [&] {
        m_hw->camera().open();
        drivers::LightsOn lights(m_hw->light(), m_config.light.warmup_s);
        const auto f = m_hw->camera().grab(m_config.rail.park_mm, std::chrono::milliseconds(static_cast<long>(
                                                                          m_config.camera.grab_timeout_s * 1000)));
        drivers::check_frame(*f, m_config.camera.width, m_config.camera.height, m_hw->camera().describe());
        return m_hw->camera().describe();
    });
    try {
        m_db.record_self_test({utc_text(wall_clock_s()), r.ok, r.passed, r.failed, CAPWATCH_VERSION});
    } catch (const std::exception& e) {
        spdlog::error("self-test not recorded in the database: {}", e.what());
    }
    {
        const std::lock_guard lock(m_status_mutex);
        m_self_test = r;
    }
    if (m_mqtt)
        m_worker.submit([this] { refresh_status(); });
    return r;
}

void ScanDaemon::rebuild_drivers() {
    m_hw.reset(); // the old ones let go of their devices first
    m_hw = std::make_unique<Hardware>(m_config, rail_log());
    m_hw->rail().init();
    m_hw->camera().open();
}

void ScanDaemon::reconfigure(Config config) {
    m_config = std::move(config);
    rebuild_drivers();
}

void ScanDaemon::record_gap(double slot_s, const std::string& reason) {
    spdlog::warn("slot {} not scanned: {}", utc_text(slot_s), reason);
    const double bed_s = bed_clock_s(slot_s);
    m_worker.submit([this, bed_s, reason] { m_db.record_gap(utc_text(bed_s), bed_s, reason); });
}

bool ScanDaemon::bed_clock_scaled() const {
    return m_config.camera.backend == "sim" && m_config.simulator.bed_time_scale != 1.0;
}

double ScanDaemon::bed_clock_s(double wall_s) const {
    if (!bed_clock_scaled() || m_first_slot_s < 0)
        return wall_s;
    return m_bed_origin_s + (wall_s - m_first_slot_s) * m_config.simulator.bed_time_scale;
}

void ScanDaemon::drain() { m_worker.drain(); }

void ScanDaemon::heartbeat() {
    const double now_s = steady_clock_s();
    if (now_s - m_alive_marked_s < kAliveEvery_s || m_scans_in_flight.load() > 0 || m_worker.queued() > 0)
        return;
    m_alive_marked_s = now_s;
    m_worker.submit([this] { mark_alive(); });
}

void ScanDaemon::mark_alive() {
    try {
        m_db.mark_alive(m_run_id, now_instant());
    } catch (const std::exception& e) {
        spdlog::warn("run not marked alive: {}", e.what());
    }
}

void ScanDaemon::end_run() {
    m_worker.submit([this] {
        try {
            m_db.end_run(m_run_id, now_instant());
        } catch (const std::exception& e) {
            spdlog::warn("clean stop not recorded: {}", e.what());
        }
    });
    m_worker.drain();
}

Activity ScanDaemon::activity() const {
    const std::lock_guard lock(m_activity_mutex);
    return m_activity;
}

void ScanDaemon::set_activity(std::string Activity::*which, std::string text) {
    const std::lock_guard lock(m_activity_mutex);
    m_activity.*which = std::move(text);
}

void ScanDaemon::watchdog() {
    const double limit_s = m_config.schedule.processing_stall_s > 0
                               ? m_config.schedule.processing_stall_s
                               : std::max(60.0, 2 * 60.0 * m_config.schedule.interval_min);
    const double busy_s = m_worker.busy_s();
    if (busy_s > limit_s) {
        // No ping: systemd's watchdog restarts a daemon whose processing hangs.
        if (!m_stall_logged.exchange(true))
            spdlog::error("processing has run {:.1f} s (over {:.1f} s): watchdog pings held back", busy_s, limit_s);
        return;
    }
    m_stall_logged = false;
    m_notify.watchdog();
}

CaptureReport ScanDaemon::scan(double slot_s) {
    const bool first_of_run = m_first_slot_s < 0;
    if (first_of_run) {
        m_first_slot_s = slot_s;
        m_bed_origin_s = m_bed_start_s = slot_s;
        const bool simulated = m_config.camera.backend == "sim";
        const auto stored = simulated ? m_db.scan_time_range() : std::nullopt;
        if (stored) {
            // The flush began with the first stored scan, whatever the
            // clock's scale: a restart carries the bed's age on.
            m_bed_start_s = stored->first;
            // A scaled bed clock resumes one bed interval after the last
            // stored scan, or now if the wall clock has overtaken it.
            if (bed_clock_scaled()) {
                const double interval_bed_s =
                    m_config.schedule.interval_min * 60.0 * m_config.simulator.bed_time_scale;
                m_bed_origin_s = std::max(slot_s, stored->second + interval_bed_s);
            }
        }
    }
    CaptureReport rep;
    const long long seq = m_next_seq++;
    rep.scan_id = storage::scan_id_of(seq);
    storage::ScanInfo info;
    info.scan_id = rep.scan_id;
    const std::optional<bool> clock_synced =
        clock_synchronised(m_config.schedule.clock_sync, m_config.schedule.clock_synced_file);
    if (clock_synced != m_clock_synced && clock_synced.has_value())
        (*clock_synced ? spdlog::info("the clock is synchronised: scans from {} on are marked so", rep.scan_id)
                       : spdlog::warn("the clock is not synchronised (no NTP yet; a Jetson without an RTC battery "
                                      "boots with a stale time): scans from {} on are marked clock_synced = 0",
                                      rep.scan_id));
    m_clock_synced = clock_synced;
    const double now_bed_s = bed_clock_s(wall_clock_s());
    const double shift_s = clock_shift_s(now_bed_s);
    const double started_s = std::floor(now_bed_s + shift_s); // whole seconds, as people read it
    m_last_started_s = std::max(m_last_started_s, started_s);
    info.started_at = utc_text(started_s);
    // The simulated bed grows with the daemon's clock, scaled; a clock
    // behind the first stored scan never makes it younger than start_h.
    const double bed_age_s = std::max(0.0, bed_clock_s(slot_s) - m_bed_start_s);
    if (first_of_run && m_config.camera.backend == "sim")
        spdlog::info("simulator: the bed is {:.0f} s past its first stored scan ({:.3f} h old) at scan {}",
                     bed_age_s, m_config.simulator.start_h + bed_age_s / 3600.0, rep.scan_id);
    m_hw->begin_scan(static_cast<int>(seq), m_config.simulator.start_h + bed_age_s / 3600.0);

    CaptureHooks hooks;
    hooks.abort_reason = [this]() -> std::string {
        if (m_stop)
            return "the daemon is stopping";
        if (std::string s = m_hw->asserted_switch(); !s.empty())
            return s + " is asserted";
        return {};
    };
    // SIGTERM parks the rail; a door or an e-stop never moves it.
    hooks.may_park = [this] { return m_stop && m_hw->asserted_switch().empty(); };
    hooks.progress = [this, id = rep.scan_id](const std::string& step) {
        set_activity(&Activity::capture, "scan " + id + ": " + step);
        watchdog();
    };
    CaptureOutcome cap = capture_scan(m_hw->rail(), m_hw->camera(), m_hw->light(), m_config, hooks);
    set_activity(&Activity::capture, "");
    rep.status = cap.status;
    rep.reason = cap.reason;
    rep.capture_s = cap.seconds;
    rep.frames = cap.frames.size();
    for (size_t i = 0; i < cap.frames.size(); ++i) {
        const double wall_s = std::chrono::duration<double>(cap.frames[i].frame->wall_time.time_since_epoch()).count();
        info.frames.push_back(storage::frame_info(static_cast<int>(i), cap.frames[i].rail_mm,
                                                  utc_text(std::max(started_s, bed_clock_s(wall_s) + shift_s))));
    }
    const bool failed = cap.status == "failed";
    const std::string captured_at = utc_text(std::max(started_s, bed_clock_s(wall_clock_s()) + shift_s));
    // The frames go to the processing thread with a copy of the config they
    // were taken under (a SIGHUP may change ours meanwhile).
    ++m_scans_in_flight;
    rep.queue_wait_s = m_worker.submit(
        [this, config = m_config, info = std::move(info), cap = std::move(cap), captured_at, clock_synced]() mutable {
            ScanSummary sum;
            sum.scan_id = info.scan_id;
            sum.capture_s = cap.seconds;
            sum.frames = cap.frames.size();
            set_activity(&Activity::processing, "scan " + sum.scan_id + ": stitch, segment, track");
            try {
                process(config, info, std::move(cap), captured_at, clock_synced, sum);
                sum.failed_stage.clear();
            } catch (const std::exception& e) {
                // Not stored (the database locked for 15 s, a full disk): the
                // daemon goes on, and the tracker restarts from what is stored.
                // `sum` keeps what the stages before the failure did.
                sum.status = "failed";
                sum.reason = std::string("not stored: ") + e.what();
                // Locked: another writer holds the database, and a row of our
                // own would wait for it again.
                if (!dynamic_cast<const storage::DbLocked*>(&e))
                    record_unstored(config, info, captured_at, sum.reason,
                                    dynamic_cast<const storage::DbFull*>(&e) ||
                                        free_bytes(config.storage.state_dir) < config.storage.min_free_mb * 1e6,
                                    clock_synced);
                try {
                    m_tracker = restored_tracker(m_db, pipeline::TrackConfig{});
                } catch (const std::exception& again) {
                    spdlog::error("tracker not restored: {}", again.what());
                }
            }
            set_activity(&Activity::processing, "");
            mark_alive();
            if (m_reserve.bytes() > 0 && !m_reserve.held() &&
                m_reserve.ensure(free_bytes(config.storage.state_dir), config.storage.min_free_mb * 1e6))
                spdlog::info("storage: free space is back; the {:.1f} MB reserve is held again",
                             config.storage.reserve_mb);
            m_stored_failures_in_a_row = sum.status == "failed" ? m_stored_failures_in_a_row + 1 : 0;
            --m_scans_in_flight; // before the refresh reads the next slot (set_next_scan_at)
            if (m_mqtt) {
                m_mqtt->wake();
                refresh_status();
            }
            if (m_on_done)
                m_on_done(sum);
        });
    if (rep.queue_wait_s > 1.0)
        spdlog::warn("the scan loop waited {:.1f} s for processing to catch up", rep.queue_wait_s);

    if (!failed) {
        m_failures_in_a_row = 0;
    } else if (++m_failures_in_a_row >= m_config.schedule.reinit_after_failures && !m_stop) {
        spdlog::warn("{} failed scans in a row: re-initialising the drivers", m_failures_in_a_row);
        try {
            rebuild_drivers();
            m_failures_in_a_row = 0;
        } catch (const std::exception& e) {
            spdlog::error("drivers could not be re-initialised: {}", e.what());
        }
    }
    return rep;
}

void ScanDaemon::record_unstored(const Config& config, const storage::ScanInfo& info, const std::string& captured_at,
                                 const std::string& reason, bool disk_full, std::optional<bool> clock_synced) {
    if (disk_full && m_reserve.release())
        spdlog::warn("storage: disk full; the {:.1f} MB reserve is given up to record scan {} as failed",
                     config.storage.reserve_mb, info.scan_id);
    try {
        store_failed_scan(m_db, info, captured_at, reason, config, clock_synced);
    } catch (const std::exception& e) {
        spdlog::error("scan {} could not be recorded as failed either: {}", info.scan_id, e.what());
    }
}

double ScanDaemon::clock_shift_s(double now_bed_s) {
    const double behind_s = m_last_started_s - now_bed_s;
    if (behind_s <= 0) {
        if (m_clock_behind)
            spdlog::info("the clock has caught up with the last stored scan; times are the clock's again");
        m_clock_behind = false;
        return 0;
    }
    if (!m_clock_behind)
        spdlog::warn("the clock is {:.0f} s behind the last stored scan (it jumped back, or booted stale): scans are "
                     "stamped at that scan's time until it catches up, so no stored time runs backwards",
                     behind_s);
    m_clock_behind = true;
    return behind_s;
}

void ScanDaemon::process(const Config& config, storage::ScanInfo info, CaptureOutcome cap,
                         const std::string& captured_at, std::optional<bool> clock_synced, ScanSummary& sum) {
    storage::crash_point("process.start");
    std::vector<storage::FrameImages> images;
    for (const CapturedFrame& f : cap.frames)
        images.push_back({f.frame->bgr, f.frame->depth});
    cap.frames.clear(); // the images above hold what is needed
    const storage::CaptureInfo ci = capture_info(config, "capwatchd");
    if (cap.status == "failed") {
        sum.status = "failed";
        sum.reason = cap.reason;
        sum.failed_stage = "store"; // only if storing the failed scan's row fails
        with_lock_retries(info.scan_id,
                          [&] { store_failed_scan(m_db, info, captured_at, cap.reason, config, clock_synced); });
        sum.failed_stage.clear();
        // The frames a failed scan got are the ones worth looking at.
        keep_files(config, ci, info, images);
        return;
    }
    const std::vector<storage::FrameImages> raw = images; // shares the pixels
    sum.failed_stage = "processing";
    const std::vector<pipeline::Frame> frames = to_pipeline_frames(info, std::move(images));
    const ProcessedScan p = process_scan(info, frames, to_pipeline(ci.camera), to_pipeline(ci.bed), config, 0.0,
                                         &m_tracker, &m_last_rig);
    if (!p.geometry_concern.empty())
        spdlog::warn("scan {}: the mosaic's geometry is suspect: {}", info.scan_id, p.geometry_concern);
    const storage::ScanExport& e = p.exported;
    sum.stitch_ms = e.timing("stitch");
    sum.segment_ms = e.timing("segment");
    sum.track_ms = e.timing("track");
    sum.caps = e.mushrooms.size();
    sum.failed_stage = "store";
    set_activity(&Activity::processing, "scan " + info.scan_id + ": store");
    // Room first: a disk under the floor loses raw frames and old exports
    // before it loses this scan. Still under it, the scan's rows are stored
    // without its export; once the reserve has gone to a failed scan's row,
    // what is left is kept for more such rows.
    const double floor_bytes = config.storage.min_free_mb * 1e6;
    fs::path export_root = config.storage.export_root();
    std::string reason = cap.reason;
    if (double free = free_bytes(config.storage.state_dir); free >= 0 && free < floor_bytes) {
        apply_retention(config);
        free = free_bytes(config.storage.state_dir);
        if (free >= 0 && free < floor_bytes) {
            char why[160];
            std::snprintf(why, sizeof why, "disk full: %.1f MB free in %s, under storage.min_free_mb", free / 1e6,
                          config.storage.state_dir.c_str());
            if (m_reserve.bytes() > 0 && !m_reserve.held())
                throw storage::DbFull(std::string(why) + "; only the failed scan's row is written");
            export_root.clear();
            reason += std::string(reason.empty() ? "" : "; ") + "export not written: " + why;
        }
    }
    const auto t_store = std::chrono::steady_clock::now();
    with_lock_retries(info.scan_id, [&] {
        sum.caps = store_processed_scan(m_db, info, p, config, export_root, reason, clock_synced);
    });
    sum.store_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t_store).count();
    sum.failed_stage.clear();
    sum.events = p.track.events.size();
    sum.status = !reason.empty() || !e.warnings.empty() ? "partial" : "ok";
    sum.reason = reason;
    set_activity(&Activity::processing, "scan " + info.scan_id + ": raw frames and retention");
    keep_files(config, ci, info, raw);
}

void ScanDaemon::keep_files(const Config& config, const storage::CaptureInfo& ci, const storage::ScanInfo& info,
                            const std::vector<storage::FrameImages>& frames) {
    if (config.storage.keep_raw_frames && !frames.empty()) {
        try {
            if (!m_raw_writer || m_raw_writer->root() != config.storage.raw_root())
                m_raw_writer = storage::CaptureSetWriter::open_or_create(config.storage.raw_root(), ci);
            m_raw_writer->write_scan(info, frames, std::nullopt);
        } catch (const std::exception& e) {
            m_raw_writer.reset();
            spdlog::warn("raw frames of scan {} not kept: {}", info.scan_id, e.what());
        }
    }
    apply_retention(config);
}

void ScanDaemon::apply_retention(const Config& config) {
    const auto mb = [](double v) { return static_cast<std::uintmax_t>(v * 1e6); };
    const std::vector<storage::RetentionTier> tiers = {
        {"raw frames", config.storage.raw_root() / "scans", config.storage.raw_frames.max_age_h * 3600.0,
         mb(config.storage.raw_frames.max_mb)},
        {"exports", config.storage.export_root(), config.storage.exports.max_age_h * 3600.0,
         mb(config.storage.exports.max_mb)},
    };
    const fs::path state_dir = config.storage.state_dir;
    const storage::RetentionReport r = storage::apply_retention(
        tiers, fs::file_time_type::clock::now(), [&] { return free_bytes(state_dir); }, config.storage.min_free_mb * 1e6);
    if (const std::string line = r.summary(); !line.empty())
        (r.free_space_short ? spdlog::warn("retention: {}", line) : spdlog::info("retention: {}", line));
}

} // namespace capwatch::app
