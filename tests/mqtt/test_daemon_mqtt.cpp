// capwatchd on the simulated rig, publishing to a real Mosquitto broker.
#include "capwatch/storage/growth_db.h"

#include "daemon_process.h"
#include "mqtt_broker.h"
#include "temp_dir.h"

#include <catch2/catch.hpp>
#include <nlohmann/json.hpp>

#include <fcntl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <fstream>
#include <map>
#include <set>

using namespace capwatch;
using nlohmann::json;

namespace {

// Runs capwatchd to its end; its exit code (-1: still running after `limit_s`).
int run_daemon(const std::filesystem::path& config, int cycles, const std::filesystem::path& log, double limit_s) {
    const pid_t pid = ::fork();
    if (pid == 0) {
        const int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
        ::dup2(fd, 1);
        ::dup2(fd, 2);
        const std::string n = std::to_string(cycles);
        ::execl(CAPWATCH_DAEMON, CAPWATCH_DAEMON, "--config", config.c_str(), "--cycles", n.c_str(),
                static_cast<char*>(nullptr));
        ::_exit(127);
    }
    int status = 0;
    const bool done = testing::wait_for([&] { return ::waitpid(pid, &status, WNOHANG) == pid; }, limit_s);
    if (!done) {
        ::kill(pid, SIGKILL);
        ::waitpid(pid, nullptr, 0);
        return -1;
    }
    return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
}

std::string read_text(const std::filesystem::path& file) {
    std::ifstream in(file);
    return std::string(std::istreambuf_iterator<char>(in), {});
}

} // namespace

TEST_CASE("capwatchd: each stored scan goes to the broker with its events and harvest list, the status and "
          "discovery retained, offline on stop",
          "[broker][cli][daemon]") {
    testing::MosquittoBroker broker;
    testing::Subscriber sub(broker.port(), "#", "daemon-watch");
    testing::TempDir dir("daemon-mqtt");
    const auto config = dir / "rig.yaml";
    // The daemon tests' rig, without the API, a little older, publishing.
    std::string rig = testing::daemon_rig_yaml();
    rig.replace(rig.find("start_h: 36.0"), 13, "start_h: 40.0");
    rig.replace(rig.find("api:\n  port: 0\n"), 16, "api:\n  enabled: false\n");
    std::ofstream(config) << rig << "schedule:\n  interval_min: 0.05\nmqtt:\n  enabled: true\n  room: grow-1\n  port: "
                          << broker.port() << "\n  keepalive_s: 5\nstorage:\n  state_dir: '" << (dir / "state").string()
                          << "'\n";
    const int rc = run_daemon(config, 4, dir / "capwatchd.log", 300);
    INFO(read_text(dir / "capwatchd.log"));
    REQUIRE(rc == 0);

    const storage::GrowthDb db = storage::GrowthDb::open(dir / "state" / "growth.db", true);
    const auto scans = db.scans();
    REQUIRE(scans.size() == 4);
    CHECK(db.outbox_stats().pending == 0); // every message acknowledged before the daemon stopped
    REQUIRE(testing::wait_for([&] { return sub.count() > 0; }, 5));
    std::this_thread::sleep_for(std::chrono::milliseconds(300));

    std::map<std::string, json> summaries; // by scan id
    std::set<std::string> discovery;
    json last_status, last_harvest;
    bool said_last_scan = false;
    size_t events = 0;
    for (const auto& m : sub.messages()) {
        if (m.topic.starts_with("homeassistant/")) {
            discovery.insert(m.topic);
            continue;
        }
        const json j = json::parse(m.payload);
        CHECK(j["room"] == "grow-1");
        if (m.topic == "capwatch/grow-1/scan")
            summaries[j["scan_id"]] = j;
        else if (m.topic == "capwatch/grow-1/status") {
            last_status = j;
            said_last_scan |= j["state"] == "online" && j["last_scan"].is_object() &&
                              j["last_scan"]["scan_id"] == "000004" && j["caps_on_bed"].is_number();
        }
        else if (m.topic == "capwatch/grow-1/harvest")
            last_harvest = j;
        else if (m.topic == "capwatch/grow-1/event")
            ++events;
    }
    REQUIRE(summaries.size() == 4);
    for (const auto& s : scans) {
        INFO(s.scan_id);
        REQUIRE(summaries.count(s.scan_id) == 1);
        const json& j = summaries[s.scan_id];
        CHECK(j["status"] == s.status);
        CHECK(j["started_at"] == s.started_at);
        long seen = 0;
        for (const auto& c : j["caps"])
            seen += c["seen"].get<bool>();
        CHECK(seen == s.mushrooms); // the caps this scan saw
    }
    CHECK(events >= static_cast<size_t>(scans.front().mushrooms)); // at least each cap's "appeared"
    CHECK(last_harvest["scan_id"] == scans.back().scan_id);
    CHECK(said_last_scan);
    CHECK(last_status["state"] == "offline"); // the goodbye after the last scan
    CHECK(discovery.size() == 6);
}
