// capwatchd as systemd runs it: its own process, the simulated rig, and a
// test socket in NOTIFY_SOCKET that receives what systemd would.
#include "capwatch/daemon/common/time_text.h"
#include "capwatch/storage/capture_set.h"
#include "capwatch/storage/growth_db.h"

#include <httplib.h>
#include <nlohmann/json.hpp>
#include <regex>

#include "daemon_process.h"
#include "temp_dir.h"

#include <catch2/catch.hpp>
#include <sqlite3.h>

#include <atomic>
#include <chrono>
#include <mutex>
#include <csignal>
#include <fstream>
#include <sstream>
#include <thread>

#include <fcntl.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

using capwatch::testing::Daemon;
using capwatch::testing::NotifySocket;
using capwatch::testing::read_file;
using capwatch::testing::TempDir;
using capwatch::testing::write_config;
using Catch::Matchers::Contains;
namespace fs = std::filesystem;

namespace {

const std::string kRig = capwatch::testing::daemon_rig_yaml();

// The API port capwatchd logged when it started (the configs ask for any free one).
int api_port(const fs::path& log) {
    std::smatch port;
    const std::string text = read_file(log);
    REQUIRE(std::regex_search(text, port, std::regex("api: http://127.0.0.1:([0-9]+)/")));
    return std::stoi(port[1]);
}

// The rig with 17 stops of 0.25 s settle, a capture of over 4 s, scanning
// in 3 s slots.
fs::path write_slow_capture_config(const fs::path& dir) {
    std::string rig = kRig;
    rig.replace(rig.find("settle_s: 0.0"), 13, "settle_s: 0.25");
    return write_config(dir, "rig.yaml", rig + "schedule:\n  interval_min: 0.05\n");
}

// Stitch, segment, track and store of `scan_id`, in seconds, from its log line.
double processing_seconds(const std::string& log, const std::string& scan_id) {
    std::smatch m;
    const std::regex line("scan " + scan_id + R"( [a-z]+: .*stitch ([0-9.]+) ms, segment ([0-9.]+) ms, track ([0-9.]+) ms, store ([0-9.]+) ms)");
    if (!std::regex_search(log, m, line))
        return 0;
    return (std::stod(m[1]) + std::stod(m[2]) + std::stod(m[3]) + std::stod(m[4])) / 1000.0;
}

size_t count_containing(const std::vector<std::string>& messages, const std::string& text) {
    return static_cast<size_t>(std::count_if(messages.begin(), messages.end(),
                                             [&](const std::string& m) { return m.find(text) != std::string::npos; }));
}

} // namespace

// Another connection's write lock on the growth database, as a person's
// sqlite3 shell takes it, held until release() or the end of the scope.
class WriteLock {
public:
    explicit WriteLock(const fs::path& db) {
        REQUIRE(sqlite3_open(db.c_str(), &m_db) == SQLITE_OK);
        REQUIRE(sqlite3_exec(m_db, "BEGIN EXCLUSIVE", nullptr, nullptr, nullptr) == SQLITE_OK);
    }
    WriteLock(const WriteLock&) = delete;
    WriteLock& operator=(const WriteLock&) = delete;
    ~WriteLock() { release(); }
    void release() {
        if (!m_db)
            return;
        sqlite3_exec(m_db, "ROLLBACK", nullptr, nullptr, nullptr);
        sqlite3_close(m_db);
        m_db = nullptr;
    }

private:
    sqlite3* m_db = nullptr;
};

TEST_CASE("capwatchd: READY after the self-test, watchdog pings, a STATUS per scan", "[cli][daemon]") {
    TempDir dir("capwatchd");
    const fs::path cfg = write_config(dir.path(), "rig.yaml", kRig + "schedule:\n  interval_min: 0.05\n");
    NotifySocket sock(dir / "notify.sock");
    Daemon d({"--config", cfg.string(), "--cycles", "2"}, sock.path(), dir / "log.txt", true);
    const int rc = d.wait(std::chrono::seconds(60));
    const std::string log = read_file(dir / "log.txt");
    INFO(log);
    REQUIRE(rc == 0);
    std::this_thread::sleep_for(std::chrono::milliseconds(200)); // the last datagrams
    const std::vector<std::string> m = sock.drain();
    REQUIRE(count_containing(m, "READY=1") == 1);
    // READY comes after the self-test and before the first scan's STATUS.
    const auto ready = std::find_if(m.begin(), m.end(), [](const std::string& s) { return s.find("READY=1") != std::string::npos; });
    const auto first_scan = std::find_if(m.begin(), m.end(), [](const std::string& s) { return s.find("last scan 000001") != std::string::npos; });
    REQUIRE(first_scan != m.end());
    CHECK(ready < first_scan);
    CHECK(count_containing(m, "last scan 000002") == 1);
    // Two scans 3 s apart with a 1 s watchdog: pinged at least every 0.5-1 s.
    CHECK(count_containing(m, "WATCHDOG=1") >= 4);
    CHECK(count_containing(m, "STOPPING=1") == 1);
    CHECK_THAT(log, Contains("self-test: rail") && Contains("scan 000002"));
    const auto db = capwatch::storage::GrowthDb::open(dir / "state" / "growth.db", true);
    const auto scans = db.scans();
    REQUIRE(scans.size() == 2);
    CHECK(scans[1].mushrooms > 100);
    CHECK(fs::is_regular_file(dir / "state" / "exports" / "000002" / "scan.json"));
}

TEST_CASE("capwatchd on the simulator: a restart carries the bed clock on, so stored times never run backwards",
          "[cli][daemon]") {
    TempDir dir("capwatchd-restart");
    const fs::path cfg = write_config(dir.path(), "rig.yaml", kRig + "schedule:\n  interval_min: 0.05\n");
    for (int run = 0; run < 2; ++run) {
        NotifySocket sock(dir / ("notify" + std::to_string(run) + ".sock"));
        Daemon d({"--config", cfg.string(), "--cycles", "2"}, sock.path(), dir / "log.txt", false);
        const int rc = d.wait(std::chrono::seconds(120));
        INFO(read_file(dir / "log.txt"));
        REQUIRE(rc == 0);
    }
    const auto db = capwatch::storage::GrowthDb::open(dir / "state" / "growth.db", true);
    const auto scans = db.scans();
    REQUIRE(scans.size() == 4);
    // The bed runs 200x: a 3 s slot is 10 bed minutes. Before, the second
    // run started again from the wall clock, hours behind the first run's.
    std::vector<double> t;
    for (const auto& s : scans)
        t.push_back(capwatch::app::parse_utc(s.started_at).value_or(0.0));
    for (size_t i = 1; i < t.size(); ++i) {
        INFO(scans[i - 1].started_at << " then " << scans[i].started_at);
        // About one bed interval (10 min) apart; a capture that starts 50 ms
        // late is 10 bed seconds late, so half an interval is the bound.
        CHECK(t[i] - t[i - 1] >= 300.0);
        CHECK(scans[i].scan_id > scans[i - 1].scan_id);
    }
    const auto range = db.scan_time_range();
    REQUIRE(range);
    CHECK(range->first == Approx(t.front()));
    CHECK(range->second == Approx(t.back()));
}

TEST_CASE("capwatchd on the simulator with the bed clock at wall time: a restart carries the bed's age on",
          "[cli][daemon]") {
    TempDir dir("capwatchd-restart");
    const fs::path cfg = write_config(dir.path(), "rig.yaml",
                                      capwatch::testing::fast_rig_yaml(1.0) + "schedule:\n  interval_min: 0.01\n");
    std::vector<std::string> logs;
    for (int run = 0; run < 2; ++run) {
        const fs::path log = dir / ("log" + std::to_string(run) + ".txt");
        Daemon d({"--config", cfg.string(), "--cycles", "2"}, "", log, false);
        INFO(read_file(log));
        REQUIRE(d.wait(std::chrono::seconds(120)) == 0);
        logs.push_back(read_file(log));
        if (run == 0)
            std::this_thread::sleep_for(std::chrono::seconds(2));
    }
    // The first run starts the bed at start_h; the second goes on from the
    // first stored scan (before, it started again at start_h).
    const auto seconds_past = [](const std::string& log) {
        const std::string key = "simulator: the bed is ";
        const size_t at = log.find(key);
        REQUIRE(at != std::string::npos);
        return std::stod(log.substr(at + key.size()));
    };
    INFO(logs[0] << "\n---\n" << logs[1]);
    CHECK(seconds_past(logs[0]) == 0.0);
    CHECK(seconds_past(logs[1]) >= 2.0);
}

TEST_CASE("capwatchd: a grab that hangs stops the watchdog pings until it returns", "[cli][daemon][fault]") {
    TempDir dir("capwatchd");
    // The self-test's grab is the first; the 6th is stop 4 of the scan. It
    // stalls 3 s, inside a 5 s grab timeout: the scan completes.
    std::string rig = kRig;
    rig.replace(rig.find("  start_h: 36.0\n"), 15, "  start_h: 36.0\n  stall_grab: 6\n  stall_s: 3.0\n");
    rig.replace(rig.find("camera:\n"), 8, "camera:\n  grab_timeout_s: 5.0\n");
    const fs::path cfg = write_config(dir.path(), "rig.yaml", rig + "schedule:\n  interval_min: 0.05\n");
    NotifySocket sock(dir / "notify.sock");
    Daemon d({"--config", cfg.string(), "--cycles", "1"}, sock.path(), dir / "log.txt", true);
    const int rc = d.wait(std::chrono::seconds(60));
    const std::string log = read_file(dir / "log.txt");
    INFO(log);
    REQUIRE(rc == 0);
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
    const std::vector<double> pings = sock.seconds_of("WATCHDOG=1");
    REQUIRE(pings.size() >= 4);
    // One silence as long as the stall, while the scan was at that stop;
    // everywhere else the pings come at least every second (WATCHDOG_USEC/2
    // from the waiting loop, each step during capture).
    double longest = 0;
    int long_gaps = 0;
    for (size_t i = 1; i < pings.size(); ++i) {
        const double gap = pings[i] - pings[i - 1];
        longest = std::max(longest, gap);
        long_gaps += gap > 1.5;
    }
    CHECK(longest >= 2.8);
    CHECK(longest < 4.0);
    CHECK(long_gaps == 1);
    const auto db = capwatch::storage::GrowthDb::open(dir / "state" / "growth.db", true);
    REQUIRE(db.scans().size() == 1);
    CHECK(db.scans()[0].status != "failed");
}

TEST_CASE("capwatchd: processing that runs past schedule.processing_stall_s holds back the watchdog pings", "[cli][daemon][fault]") {
    // A 0.35 mm/px mosaic of the small camera's frames takes over a second
    // to process here (0.8 s where it is fastest), against a 0.05 s limit.
    // Slots are 12 s apart, so the loop is waiting, and pinging, while scan
    // 1 is processed.
    std::string rig = kRig;
    rig.replace(rig.find("  mm_per_px: 4.0"), 16, "  mm_per_px: 0.35");
    // The pings in the last part of scan 1's processing (its STATUS is sent
    // when the processing ends), and the log. Limits follow the speed this
    // machine has today: the processing time the daemon logged sets the
    // window, and the stop (which drains a scan already queued) may take a
    // few times it.
    const auto run = [&](double stall_s) {
        TempDir dir("capwatchd");
        const fs::path cfg = write_config(dir.path(), "rig.yaml",
                                          rig + "schedule:\n  interval_min: 0.2\n  processing_stall_s: " +
                                              std::to_string(stall_s) + "\n");
        NotifySocket sock(dir / "notify.sock");
        Daemon d({"--config", cfg.string()}, sock.path(), dir / "log.txt", true);
        REQUIRE(sock.wait_for("last scan 000001", std::chrono::seconds(600)));
        const double processing_s = processing_seconds(read_file(dir / "log.txt"), "000001");
        ::kill(d.pid, SIGTERM);
        const int rc = d.wait(std::chrono::seconds(30 + static_cast<int>(4 * processing_s)));
        const std::string log = read_file(dir / "log.txt");
        INFO(log);
        REQUIRE(rc == 0);
        REQUIRE(processing_s > 0.5);
        const std::vector<double> done = sock.seconds_of("last scan 000001");
        REQUIRE(done.size() == 1);
        const std::vector<double> pings = sock.seconds_of("WATCHDOG=1");
        const double window_s = std::max(0.6, 0.6 * processing_s);
        const auto late = std::count_if(pings.begin(), pings.end(),
                                        [&](double t) { return t > done[0] - window_s && t < done[0]; });
        return std::make_pair(static_cast<long>(late), log);
    };
    const auto [held, held_log] = run(0.05);
    CHECK(held == 0);
    CHECK_THAT(held_log, Contains("watchdog pings held back"));
    // The same scan under the default limit (60 s): pinged throughout.
    const auto [pinged, free_log] = run(0.0);
    CHECK(pinged >= 1);
    CHECK_THAT(free_log, !Contains("held back"));
}

TEST_CASE("capwatchd: a failed self-test exits non-zero with the reason and never says READY", "[cli][daemon][bad-input]") {
    TempDir dir("capwatchd");
    // Any free API port: the default 8080 may be taken on a test machine
    // (`make demo` serves there), and a taken port stops the start first.
    const fs::path cfg = write_config(dir.path(), "rig.yaml",
                                      "rail:\n  backend: grbl\n  port: /dev/ttyCAPWATCH-none\napi:\n  port: 0\n");
    NotifySocket sock(dir / "notify.sock");
    Daemon d({"--config", cfg.string(), "--once"}, sock.path(), dir / "log.txt", false);
    const int rc = d.wait(std::chrono::seconds(30));
    const std::string log = read_file(dir / "log.txt");
    INFO(log);
    CHECK(rc == 1);
    CHECK_THAT(log, Contains("self-test: rail") && Contains("/dev/ttyCAPWATCH-none"));
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
    const std::vector<std::string> m = sock.drain();
    CHECK(count_containing(m, "READY=1") == 0);
    CHECK(count_containing(m, "STATUS=self-test failed") == 1);
    // The database holds the failed self-test with its reason.
    const auto db = capwatch::storage::GrowthDb::open(dir / "state" / "growth.db", true);
    const auto tests = db.self_tests();
    REQUIRE(tests.size() == 1);
    CHECK_FALSE(tests[0].ok);
    REQUIRE(tests[0].failed.size() == 1);
    CHECK_THAT(tests[0].failed[0], Contains("rail") && Contains("/dev/ttyCAPWATCH-none"));
    CHECK_THAT(tests[0].passed.front(), Contains("disk"));
}

TEST_CASE("capwatchd: SIGTERM while waiting stops it cleanly within the stop timeout", "[cli][daemon]") {
    TempDir dir("capwatchd");
    const fs::path cfg = write_config(dir.path(), "rig.yaml", kRig + "schedule:\n  interval_min: 60\n");
    NotifySocket sock(dir / "notify.sock");
    Daemon d({"--config", cfg.string()}, sock.path(), dir / "log.txt", false);
    REQUIRE(sock.wait_for("READY=1", std::chrono::seconds(30)));
    ::kill(d.pid, SIGTERM);
    const auto t0 = std::chrono::steady_clock::now();
    CHECK(d.wait(std::chrono::seconds(10)) == 0);
    CHECK(std::chrono::steady_clock::now() - t0 < std::chrono::seconds(3));
    CHECK(sock.wait_for("STOPPING=1", std::chrono::seconds(1)));
}

TEST_CASE("capwatchd: SIGTERM mid-scan ends the step, parks the rail and exits, the scan stored as failed", "[cli][daemon]") {
    TempDir dir("capwatchd");
    const fs::path cfg = write_slow_capture_config(dir.path()); // a capture of over 4 s to interrupt
    NotifySocket sock(dir / "notify.sock");
    Daemon d({"--config", cfg.string()}, sock.path(), dir / "log.txt", false);
    REQUIRE(sock.wait_for("READY=1", std::chrono::seconds(30)));
    httplib::Client c("127.0.0.1", api_port(dir / "log.txt"));
    // Wait until the capture is at a stop past the first few.
    bool mid_scan = false;
    for (int i = 0; i < 400 && !mid_scan; ++i) {
        if (auto r = c.Get("/api/v1/status")) {
            const auto st = nlohmann::json::parse(r->body, nullptr, false);
            const std::string capture =
                st.is_object() && st.contains("activity") ? st["activity"].value("capture", "") : "";
            mid_scan = capture.find("stop 4 ") != std::string::npos;
        }
        if (!mid_scan)
            std::this_thread::sleep_for(std::chrono::milliseconds(25));
    }
    REQUIRE(mid_scan);
    ::kill(d.pid, SIGTERM);
    const auto t0 = std::chrono::steady_clock::now();
    CHECK(d.wait(std::chrono::seconds(20)) == 0);
    CHECK(std::chrono::steady_clock::now() - t0 < std::chrono::seconds(10));
    const std::string log = read_file(dir / "log.txt");
    INFO(log);
    CHECK_THAT(log, Contains("aborted: the daemon is stopping; parked"));
    const auto db = capwatch::storage::GrowthDb::open(dir / "state" / "growth.db", true);
    REQUIRE(db.scans().size() == 1);
    CHECK(db.scans()[0].status == "failed");
}

TEST_CASE("capwatchd: a scan that overruns its slot leaves gaps, not a burst of scans", "[cli][daemon]") {
    TempDir dir("capwatchd");
    const fs::path cfg = write_slow_capture_config(dir.path()); // over 4 s a capture, slots 3 s apart
    NotifySocket sock(dir / "notify.sock");
    Daemon d({"--config", cfg.string(), "--cycles", "2"}, sock.path(), dir / "log.txt", false);
    const int rc = d.wait(std::chrono::seconds(60));
    INFO(read_file(dir / "log.txt"));
    REQUIRE(rc == 0);
    const auto db = capwatch::storage::GrowthDb::open(dir / "state" / "growth.db", true);
    CHECK(db.scans().size() == 2);
    const auto gaps = db.gaps();
    REQUIRE(gaps.size() >= 1);
    CHECK_THAT(gaps[0].reason, Contains("scan 000001 was still running"));
}

TEST_CASE("capwatchd keeps raw frames as a capture set and holds exports to their budget, the database whole", "[cli][daemon]") {
    TempDir dir("capwatchd");
    const fs::path cfg = write_config(dir.path(), "rig.yaml", kRig + "schedule:\n  interval_min: 0.05\n", "state",
                                      "  raw_frames:\n    keep: true\n  exports:\n    max_mb: 0.001\n");
    NotifySocket sock(dir / "notify.sock");
    Daemon d({"--config", cfg.string(), "--cycles", "3"}, sock.path(), dir / "log.txt", false);
    const int rc = d.wait(std::chrono::seconds(90));
    const std::string log = read_file(dir / "log.txt");
    INFO(log);
    REQUIRE(rc == 0);
    // The raw frames read back as a capture set (capture-format.md) that
    // `capwatch replay` could run again.
    const auto raw = capwatch::storage::CaptureSet::open(dir / "state" / "raw");
    REQUIRE(raw.scan_ids() == std::vector<std::string>{"000001", "000002", "000003"});
    const auto scan = raw.read_scan("000002");
    REQUIRE(scan.frames.size() == 17);
    CHECK(scan.frames[1].rail_mm == Approx(60.0));
    const auto frame = raw.load_frame(scan, 16);
    CHECK(frame.rgb.cols == 320);
    CHECK(frame.depth.rows == 180);
    // A 1 kB budget keeps only the newest export; the database keeps every scan.
    CHECK_FALSE(fs::exists(dir / "state" / "exports" / "000001"));
    CHECK_FALSE(fs::exists(dir / "state" / "exports" / "000002"));
    CHECK(fs::is_regular_file(dir / "state" / "exports" / "000003" / "overlay.jpg"));
    CHECK_THAT(log, Contains("retention: exports: removed 1 scan folder(s)"));
    const auto db = capwatch::storage::GrowthDb::open(dir / "state" / "growth.db", true);
    CHECK(db.scans().size() == 3);
    size_t longest = 0;
    for (const auto& m : db.mushrooms())
        longest = std::max(longest, db.history(m.id).size());
    CHECK(longest == 3); // observations of the removed exports' scans are all there
}

TEST_CASE("capwatchd: a database locked by another process stops the start, named", "[cli][daemon][bad-input]") {
    TempDir dir("capwatchd");
    const fs::path cfg = write_config(dir.path(), "rig.yaml", kRig);
    fs::create_directories(dir / "state");
    sqlite3* other = nullptr;
    REQUIRE(sqlite3_open((dir / "state" / "growth.db").c_str(), &other) == SQLITE_OK);
    REQUIRE(sqlite3_exec(other, "CREATE TABLE t (x); BEGIN EXCLUSIVE;", nullptr, nullptr, nullptr) == SQLITE_OK);
    NotifySocket sock(dir / "notify.sock");
    Daemon d({"--config", cfg.string(), "--once"}, sock.path(), dir / "log.txt", false);
    const int rc = d.wait(std::chrono::seconds(30));
    sqlite3_exec(other, "ROLLBACK", nullptr, nullptr, nullptr);
    sqlite3_close(other);
    const std::string log = read_file(dir / "log.txt");
    INFO(log);
    CHECK(rc == 1);
    CHECK_THAT(log, Contains("start-up") && Contains("growth.db") && Contains("locked by another process"));
    CHECK(count_containing(sock.drain(), "READY=1") == 0);
}

TEST_CASE("capwatchd: a database held by another process mid-run delays a scan's store, which is retried and kept", "[cli][daemon][bad-input]") {
    TempDir dir("capwatchd");
    const fs::path cfg = write_config(dir.path(), "rig.yaml", kRig + "schedule:\n  interval_min: 0.05\n");
    NotifySocket sock(dir / "notify.sock");
    Daemon d({"--config", cfg.string(), "--cycles", "3"}, sock.path(), dir / "log.txt", false);
    REQUIRE(sock.wait_for("last scan 000001", std::chrono::seconds(60)));
    // A person's sqlite3 shell takes the write lock and holds it past one
    // 5 s busy timeout (until the daemon says it tries again; a fixed hold
    // is not enough where the capture alone takes 5 s), short of the three
    // a store gets.
    WriteLock other(dir / "state" / "growth.db");
    const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(90);
    while (read_file(dir / "log.txt").find("trying again") == std::string::npos &&
           std::chrono::steady_clock::now() < until)
        std::this_thread::sleep_for(std::chrono::milliseconds(100));
    other.release();
    const int rc = d.wait(std::chrono::seconds(60));
    const std::string log = read_file(dir / "log.txt");
    INFO(log);
    REQUIRE(rc == 0);
    CHECK_THAT(log, Contains("scan 000002") && Contains("locked by another process") && Contains("trying again"));
    // Every scan is stored whole, and the tracker carried on across the wait.
    const auto db = capwatch::storage::GrowthDb::open(dir / "state" / "growth.db", true);
    const auto scans = db.scans();
    REQUIRE(scans.size() == 3);
    for (const auto& s : scans) {
        CHECK(s.status != "failed");
        CHECK(s.mushrooms > 100);
    }
    size_t longest = 0;
    for (const auto& m : db.mushrooms())
        longest = std::max(longest, db.history(m.id).size());
    CHECK(longest == 3);
    CHECK(fs::is_regular_file(dir / "state" / "exports" / "000002" / "scan.json"));
}

TEST_CASE("capwatchd: a store that fails is logged as a store failure, with the frames it captured", "[cli][daemon][bad-input]") {
    TempDir dir("capwatchd");
    const fs::path cfg = write_config(dir.path(), "rig.yaml", kRig + "schedule:\n  interval_min: 0.05\n");
    NotifySocket sock(dir / "notify.sock");
    Daemon d({"--config", cfg.string(), "--cycles", "2"}, sock.path(), dir / "log.txt", false);
    REQUIRE(sock.wait_for("last scan 000001", std::chrono::seconds(60)));
    // The write lock held past all three of a store's 5 s waits: scan
    // 000002 is captured and processed whole, and its store fails.
    WriteLock other(dir / "state" / "growth.db");
    const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(90);
    while (std::chrono::steady_clock::now() < until && !Contains("scan 000002 failed").match(read_file(dir / "log.txt")))
        std::this_thread::sleep_for(std::chrono::milliseconds(200));
    other.release();
    REQUIRE(d.wait(std::chrono::seconds(60)) == 0);
    const std::string log = read_file(dir / "log.txt");
    INFO(log);
    // Not "0 frames, capture 0.0 s": the line is true to the stage that failed.
    CHECK_THAT(log, Contains("scan 000002 failed in store: 17 frames captured in ") && Contains(" ms, track ") &&
                        Contains("not stored: ") && Contains("locked by another process"));
    CHECK_THAT(log, !Contains("0 frames, capture 0.0 s"));
}

TEST_CASE("capwatchd --check-config: valid, or the key and line named", "[cli][daemon][bad-input]") {
    TempDir dir("capwatchd");
    const fs::path good = dir / "good.yaml", bad = dir / "bad.yaml";
    std::ofstream(good) << kRig;
    std::ofstream(bad) << "rail:\n  spacing_mm: sixty\n";
    NotifySocket sock(dir / "notify.sock");
    Daemon ok({"--config", good.string(), "--check-config"}, sock.path(), dir / "ok.txt", false);
    CHECK(ok.wait(std::chrono::seconds(10)) == 0);
    CHECK_THAT(read_file(dir / "ok.txt"), Contains("valid"));
    Daemon no({"--config", bad.string(), "--check-config"}, sock.path(), dir / "bad.txt", false);
    CHECK(no.wait(std::chrono::seconds(10)) == 1);
    CHECK_THAT(read_file(dir / "bad.txt"), Contains("bad.yaml:2") && Contains("rail.spacing_mm"));
}

TEST_CASE("capwatchd: a door switch on a GPIO chip that is not there stops the start, both named", "[cli][daemon][bad-input]") {
    TempDir dir("capwatchd");
    const fs::path cfg = write_config(
        dir.path(), "rig.yaml", kRig + "switches:\n  - name: door\n    chip: gpiochip-capwatch-none\n    line: '12'\n");
    NotifySocket sock(dir / "notify.sock");
    Daemon d({"--config", cfg.string(), "--once"}, sock.path(), dir / "log.txt", false);
    CHECK(d.wait(std::chrono::seconds(20)) == 1);
    const std::string log = read_file(dir / "log.txt");
    CHECK_THAT(log, Contains("start-up") && Contains("gpiochip-capwatch-none") && Contains("line '12'"));
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
    CHECK(count_containing(sock.drain(), "READY=1") == 0);
}

TEST_CASE("capwatchd serves its API while it waits, and a port in use stops the start", "[cli][daemon][api]") {
    TempDir dir("capwatchd");
    const fs::path cfg = write_config(dir.path(), "rig.yaml", kRig + "schedule:\n  interval_min: 60\n");
    NotifySocket sock(dir / "notify.sock");
    Daemon d({"--config", cfg.string()}, sock.path(), dir / "log.txt", false);
    REQUIRE(sock.wait_for("READY=1", std::chrono::seconds(30)));
    httplib::Client c("127.0.0.1", api_port(dir / "log.txt"));
    auto r = c.Get("/api/v1/status");
    REQUIRE(r);
    CHECK(r->status == 200);
    const auto st = nlohmann::json::parse(r->body);
    CHECK(st["self_test"]["ok"] == true);
    CHECK(st.contains("next_scan_at"));
    CHECK(st["disk_free_bytes"].get<double>() > 0);
    // Processing runs on its own thread, 10 nice steps below the scan loop
    // (which inherits ours).
    CHECK(st["processing"]["thread_nice"].get<int>() == std::min(19, ::getpriority(PRIO_PROCESS, 0) + 10));
    // Between scans both halves say so.
    CHECK(st["activity"]["capture"] == "idle");
    CHECK(st["activity"]["processing"] == "idle");
    ::kill(d.pid, SIGTERM);
    CHECK(d.wait(std::chrono::seconds(10)) == 0);

    // Another program on the configured port.
    httplib::Server other;
    const int taken = other.bind_to_any_port("127.0.0.1");
    std::string rig = kRig;
    rig.replace(rig.find("port: 0"), 7, "port: " + std::to_string(taken));
    const fs::path cfg2 = write_config(dir.path(), "taken.yaml", rig, "state2");
    Daemon busy({"--config", cfg2.string(), "--once"}, sock.path(), dir / "busy.txt", false);
    CHECK(busy.wait(std::chrono::seconds(20)) == 1);
    CHECK_THAT(read_file(dir / "busy.txt"), Contains("127.0.0.1:" + std::to_string(taken)) && Contains("in use"));
}
