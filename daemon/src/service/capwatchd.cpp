// capwatchd: the scan daemon. Run by systemd (Type=notify) on the Jetson,
// or by hand on the simulator:
//
//   capwatchd --config FILE [--once | --cycles N] [--check-config]
#include "capwatch/daemon/common/allocator.h"
#include "capwatch/daemon/common/config.h"
#include "capwatch/daemon/service/http_api.h"
#include "capwatch/daemon/service/notify.h"
#include "capwatch/daemon/service/scan_daemon.h"
#include "capwatch/daemon/service/schedule.h"
#include "capwatch/daemon/common/time_text.h"

#include <CLI/CLI.hpp>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/sinks/systemd_sink.h>
#include <spdlog/spdlog.h>

#include <atomic>
#include <chrono>
#include <csignal>
#include <mutex>
#include <cstdlib>
#include <thread>

namespace {

std::atomic<bool> g_stop{false};
std::atomic<bool> g_reload{false};

extern "C" void on_signal(int sig) {
    if (sig == SIGHUP)
        g_reload = true;
    else
        g_stop = true;
}

void install_signals() {
    struct sigaction sa {};
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    for (const int sig : {SIGTERM, SIGINT, SIGHUP})
        sigaction(sig, &sa, nullptr);
    // A peer that hangs up (a broker, an HTTP client) is an error on that
    // socket, not the end of the daemon.
    std::signal(SIGPIPE, SIG_IGN);
}

// What /api/v1/status shows: written by the scan loop, read by the HTTP
// thread, copied under a lock.
class StatusBoard {
public:
    void set(const std::string& key, nlohmann::ordered_json value) {
        const std::lock_guard lock(m_mutex);
        m_status[key] = std::move(value);
    }
    nlohmann::ordered_json get() const {
        const std::lock_guard lock(m_mutex);
        return m_status;
    }

private:
    mutable std::mutex m_mutex;
    nlohmann::ordered_json m_status = nlohmann::ordered_json::object();
};

void setup_logging(const std::string& level) {
    // Under systemd, straight to the journal with priorities; else stderr.
    std::shared_ptr<spdlog::logger> logger;
    if (std::getenv("JOURNAL_STREAM") || std::getenv("INVOCATION_ID"))
        logger = std::make_shared<spdlog::logger>("capwatchd", std::make_shared<spdlog::sinks::systemd_sink_mt>());
    else
        logger = spdlog::stderr_color_mt("capwatchd");
    logger->set_pattern(std::getenv("JOURNAL_STREAM") ? "%v" : "%Y-%m-%dT%H:%M:%S.%e %^%l%$ %v");
    spdlog::set_default_logger(logger);
    spdlog::set_level(spdlog::level::from_str(level));
}

} // namespace

int main(int argc, char** argv) {
    using namespace capwatch;
    app::keep_scan_buffers();
    CLI::App cli{"capwatchd: scans the mushroom bed on a schedule and keeps its growth database"};
    std::optional<std::filesystem::path> config_file;
    bool once = false, check_only = false;
    int cycles = 0;
    std::string log_level = "info";
    cli.add_option("--config", config_file, "config file (default: the embedded config/sim.yaml)");
    cli.add_flag("--once", once, "scan once, now, and exit");
    cli.add_option("--cycles", cycles, "scan N slots on the schedule, then exit (0: run until stopped)")
        ->check(CLI::Range(0, 100000000));
    cli.add_flag("--check-config", check_only, "validate the config and exit");
    cli.add_option("--log-level", log_level, "trace, debug, info, warn, error")
        ->check(CLI::IsMember({"trace", "debug", "info", "warn", "error"}));
    CLI11_PARSE(cli, argc, argv);
    setup_logging(log_level);
    install_signals();

    app::Notifier notify;
    app::Config config;
    try {
        config = app::config_from_option(config_file);
    } catch (const std::exception& e) {
        spdlog::error("config: {}", e.what());
        notify.status(std::string("config invalid: ") + e.what());
        return 1;
    }
    if (check_only) {
        std::printf("%s: valid (rail %s, camera %s, light %s, a scan every %.1f min)\n", config.source.c_str(),
                    config.rail.backend.c_str(), config.camera.backend.c_str(), config.light.backend.c_str(),
                    config.schedule.interval_min);
        return 0;
    }

    StatusBoard board;
    // Each scan, once stored (on the processing thread): its one log line.
    const auto on_scan_done = [&notify, &board](const app::ScanSummary& s) {
        (s.status == "failed" ? spdlog::error("{}", s.line()) : spdlog::info("{}", s.line()));
        notify.status("last scan " + s.scan_id + " " + s.status + " (" + std::to_string(s.caps) + " caps)");
        board.set("last_scan_summary", s.line());
    };
    std::unique_ptr<app::ScanDaemon> daemon;
    try {
        daemon = std::make_unique<app::ScanDaemon>(config, notify, g_stop, on_scan_done);
    } catch (const std::exception& e) {
        spdlog::error("start-up: {}", e.what());
        notify.status(std::string("start-up failed: ") + e.what());
        return 1;
    }
    std::unique_ptr<app::ApiServer> api;
    if (config.api.enabled) {
        app::ApiOptions a = app::api_options(config);
        const std::filesystem::path state_dir = config.storage.state_dir;
        const app::ScanDaemon* scanner = daemon.get(); // declared before the server: outlives it
        a.status = [&board, state_dir, scanner] {
            nlohmann::ordered_json s = board.get();
            const app::Activity now = scanner->activity();
            s["activity"] = {{"capture", now.capture.empty() ? "idle" : now.capture},
                             {"processing", now.processing.empty() ? "idle" : now.processing}};
            s["disk_free_bytes"] = app::free_bytes(state_dir);
            if (const auto m = scanner->mqtt_stats())
                s["mqtt"] = {{"connected", m->connected}, {"connections", m->connections},
                             {"published", m->published}, {"acked", m->acked}, {"last_error", m->last_error}};
            return s;
        };
        api = std::make_unique<app::ApiServer>(a);
        try {
            api->start();
        } catch (const std::exception& e) {
            spdlog::error("start-up: {}", e.what());
            notify.status(std::string("start-up failed: ") + e.what());
            daemon->end_run();
            return 1;
        }
        spdlog::info("api: http://{}:{}/api/v1/status", config.api.bind, api->port());
    }
    const app::SelfTestResult test = daemon->self_test();
    board.set("self_test", {{"ok", test.ok}, {"passed", test.passed}, {"failed", test.failed}});
    for (const auto& line : test.passed)
        spdlog::info("self-test: {}: ok", line);
    for (const auto& line : test.failed)
        spdlog::error("self-test: {}", line);
    if (!test.ok) {
        // No READY: systemd sees the start fail and restarts within its limits.
        notify.status(test.summary());
        daemon->end_run(); // it stopped on purpose: the next start says so
        return 1;
    }

    const double interval_s = config.schedule.interval_min * 60.0;
    double next_s = once ? app::wall_clock_s() : app::slot_at_or_after(app::wall_clock_s(), interval_s);
    notify.ready("ready; first scan at " + app::utc_text(next_s));
    board.set("next_scan_at", app::utc_text(next_s));
    daemon->set_next_scan_at(next_s);
    board.set("processing", {{"thread_nice", daemon->processing_nice()}, {"queue_capacity", daemon->processing_queue_capacity()}});
    board.set("hardware", {{"rail", config.rail.backend}, {"camera", config.camera.backend}, {"light", config.light.backend}});
    spdlog::info("capwatchd ready: a scan every {:g} min, the first at {}", config.schedule.interval_min,
                 app::utc_text(next_s));

    // SIGHUP: between scans, whether or not the loop had a slot to wait for
    // (a daemon whose scans overrun every slot still reloads).
    const auto reload_if_asked = [&] {
        if (!g_reload.exchange(false))
            return;
        try {
            app::Config fresh = app::config_from_option(config_file);
            daemon->reconfigure(fresh);
            spdlog::info("config reloaded from {}", fresh.source);
        } catch (const std::exception& e) {
            spdlog::error("config reload refused, the old one stays: {}", e.what());
        }
    };
    int done = 0;
    while (!g_stop) {
        reload_if_asked();
        // Wait for the slot on the monotonic clock, in short steps that feed
        // the watchdog and notice signals and wall-clock jumps.
        double wall0 = app::wall_clock_s(), steady0 = app::steady_clock_s();
        while (!g_stop && !once) {
            const double left = next_s - app::wall_clock_s();
            if (left <= 0)
                break;
            std::this_thread::sleep_for(std::chrono::duration<double>(std::min(left, 0.5)));
            daemon->watchdog();
            daemon->heartbeat();
            const double wall1 = app::wall_clock_s(), steady1 = app::steady_clock_s();
            if (app::wall_clock_jumped(wall0, steady0, wall1, steady1)) {
                spdlog::warn("the wall clock jumped by {:.0f} s; the next slot follows the new time",
                             (wall1 - wall0) - (steady1 - steady0));
                next_s = app::slot_at_or_after(wall1, interval_s);
            }
            wall0 = wall1;
            steady0 = steady1;
            reload_if_asked();
        }
        if (g_stop)
            break;
        const double scan_wall0 = app::wall_clock_s(), scan_steady0 = app::steady_clock_s();
        const app::CaptureReport s = daemon->scan(next_s);
        spdlog::debug("scan {} captured ({}): {} frames in {:.1f} s", s.scan_id, s.status, s.frames, s.capture_s);
        ++done;
        if (once || (cycles > 0 && done >= cycles))
            break;
        // A jump during the scan (NTP stepping the clock): the slots follow
        // the new time, and the time jumped over is no missed slots.
        const double scan_wall1 = app::wall_clock_s(), scan_steady1 = app::steady_clock_s();
        if (app::wall_clock_jumped(scan_wall0, scan_steady0, scan_wall1, scan_steady1)) {
            spdlog::warn("the wall clock jumped by {:.0f} s during scan {}; the next slot follows the new time",
                         (scan_wall1 - scan_wall0) - (scan_steady1 - scan_steady0), s.scan_id);
            next_s = app::slot_at_or_after(scan_wall1, interval_s);
            board.set("next_scan_at", app::utc_text(next_s));
            daemon->set_next_scan_at(next_s);
            continue;
        }
        const app::SlotPlan plan = app::plan_after(next_s, scan_wall1, interval_s);
        for (const double missed : plan.missed)
            daemon->record_gap(missed, "scan " + s.scan_id + " was still running");
        next_s = plan.next_s;
        board.set("next_scan_at", app::utc_text(next_s));
        daemon->set_next_scan_at(next_s);
    }
    notify.stopping(g_stop ? "stopping on a signal" : "done");
    // What was captured is processed and stored before the database closes
    // (at most the queue's two scans plus one running: seconds on the Jetson).
    daemon->drain();
    daemon->end_run();
    spdlog::info("capwatchd stops after {} scan(s)", done);
    return 0;
}
