#include "capwatch/daemon/scan_daemon.h"

#include "capwatch/daemon/convert.h"
#include "capwatch/daemon/process_scan.h"
#include "capwatch/daemon/scan_store.h"
#include "capwatch/daemon/time_text.h"
#include "capwatch/storage/capture_set.h"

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

drivers::RailLog rail_log() {
    return [](const std::string& line) { spdlog::info("{}", line); };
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
    std::snprintf(buf, sizeof buf,
                  "scan %s %s: %zu frames, %zu caps, %zu events; capture %.1f s, stitch %.0f ms, segment %.0f ms, "
                  "track %.0f ms, store %.0f ms%s%s",
                  scan_id.c_str(), status.c_str(), frames, caps, events, capture_s, stitch_ms, segment_ms, track_ms,
                  store_ms, reason.empty() ? "" : "; ", reason.c_str());
    return buf;
}

ScanDaemon::ScanDaemon(Config config, Notifier& notifier, const std::atomic<bool>& stop_requested)
    : m_config(std::move(config)), m_notify(notifier), m_stop(stop_requested), m_db(open_db(m_config)),
      m_hw(std::make_unique<Hardware>(m_config, rail_log())),
      m_tracker(restored_tracker(m_db, pipeline::TrackConfig{})) {}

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
        m_notify.watchdog();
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
    m_db.record_gap(utc_text(slot_s), slot_s, reason);
    spdlog::warn("slot {} not scanned: {}", utc_text(slot_s), reason);
}

ScanSummary ScanDaemon::scan(double slot_s) {
    if (m_first_slot_s < 0)
        m_first_slot_s = slot_s;
    ScanSummary sum;
    const long long seq = m_db.next_scan_number();
    sum.scan_id = storage::scan_id_of(seq);
    storage::ScanInfo info;
    info.scan_id = sum.scan_id;
    info.started_at = utc_text(std::floor(wall_clock_s())); // whole seconds: the slot, as people read it
    // The simulated bed grows with the daemon's clock, scaled.
    m_hw->begin_scan(static_cast<int>(seq),
                     m_config.simulator.start_h +
                         (slot_s - m_first_slot_s) * m_config.simulator.bed_time_scale / 3600.0);

    CaptureHooks hooks;
    hooks.abort_reason = [this]() -> std::string {
        if (m_stop)
            return "the daemon is stopping";
        if (std::string s = m_hw->asserted_switch(); !s.empty())
            return s + " is asserted";
        return {};
    };
    hooks.progress = [this](const std::string&) { m_notify.watchdog(); };
    const CaptureOutcome cap = capture_scan(m_hw->rail(), m_hw->camera(), m_hw->light(), m_config, hooks);
    sum.capture_s = cap.seconds;
    sum.frames = cap.frames.size();
    for (size_t i = 0; i < cap.frames.size(); ++i) {
        storage::FrameInfo fi;
        fi.index = static_cast<int>(i);
        fi.rail_mm = cap.frames[i].rail_mm;
        fi.captured_at = cap.frames[i].captured_at;
        info.frames.push_back(fi);
    }
    if (cap.status == "failed") {
        sum.status = "failed";
        sum.reason = cap.reason;
        store_failed_scan(m_db, info, utc_text(wall_clock_s()), cap.reason, m_config);
        if (++m_failures_in_a_row >= m_config.schedule.reinit_after_failures && !m_stop) {
            spdlog::warn("{} failed scans in a row: re-initialising the drivers", m_failures_in_a_row);
            try {
                rebuild_drivers();
                m_failures_in_a_row = 0;
            } catch (const std::exception& e) {
                spdlog::error("drivers could not be re-initialised: {}", e.what());
            }
        }
        return sum;
    }
    m_failures_in_a_row = 0;
    std::vector<storage::FrameImages> images;
    for (const CapturedFrame& f : cap.frames)
        images.push_back({f.frame->bgr, f.frame->depth});
    const storage::CaptureInfo ci = capture_info(m_config, "capwatchd");
    const std::vector<pipeline::Frame> frames = to_pipeline_frames(info, std::move(images));
    m_notify.watchdog();
    const ProcessedScan p = process_scan(info, frames, to_pipeline(ci.camera), to_pipeline(ci.bed), m_config, 0.0,
                                         &m_tracker);
    m_notify.watchdog();
    const auto t_store = std::chrono::steady_clock::now();
    sum.caps = store_processed_scan(m_db, info, p, m_config, m_config.storage.export_root(), cap.reason);
    sum.store_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t_store).count();
    sum.events = p.track.events.size();
    const storage::ScanExport& e = p.exported;
    sum.stitch_ms = e.timing("stitch");
    sum.segment_ms = e.timing("segment");
    sum.track_ms = e.timing("track");
    sum.status = cap.status == "partial" || !e.warnings.empty() ? "partial" : "ok";
    sum.reason = cap.reason;
    return sum;
}

} // namespace capwatch::app
