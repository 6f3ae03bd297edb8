#pragma once
// capwatchd as systemd runs it, for the tests that start it: its own
// process on the simulated rig, and a socket in NOTIFY_SOCKET that receives
// what systemd would.

#include "small_rig.h"

#include <catch2/catch.hpp>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <csignal>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <sstream>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include <fcntl.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

namespace capwatch::testing {
namespace fs = std::filesystem;

// The small camera, a fast simulated GRBL and a bed that grows 200x.
inline std::string daemon_rig_yaml() {
    return small_camera_yaml() + R"(rail:
  sim_speedup: 50.0
  settle_s: 0.0
light:
  warmup_s: 0.0
simulator:
  bed_time_scale: 200.0
  start_h: 36.0
api:
  port: 0
)";
}

// The same rig with the simulated rail 200x faster, so scans in slots of
// 0.6 s run back to back, and the bed clock `bed_time_scale` times the wall
// clock (1: the wall clock itself, which gaps and runs are stamped with).
inline std::string fast_rig_yaml(double bed_time_scale) {
    std::string rig = daemon_rig_yaml();
    rig.replace(rig.find("sim_speedup: 50.0"), 17, "sim_speedup: 200.0");
    rig.replace(rig.find("bed_time_scale: 200.0"), 21, "bed_time_scale: " + std::to_string(bed_time_scale));
    return rig;
}

// A datagram socket standing in for systemd's notification socket. A
// thread reads it at once, as systemd does: a full queue would block the
// sender.
class NotifySocket {
public:
    explicit NotifySocket(const fs::path& path) : m_path(path) {
        m_fd = ::socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
        REQUIRE(m_fd >= 0);
        sockaddr_un a{};
        a.sun_family = AF_UNIX;
        REQUIRE(path.string().size() < sizeof a.sun_path);
        std::snprintf(a.sun_path, sizeof a.sun_path, "%s", path.c_str());
        REQUIRE(::bind(m_fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0);
        timeval tv{0, 100000};
        ::setsockopt(m_fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
        m_reader = std::thread([this] {
            char buf[4096];
            while (!m_quit) {
                const ssize_t n = ::recv(m_fd, buf, sizeof buf, 0);
                if (n > 0) {
                    const std::lock_guard lock(m_mutex);
                    m_messages.emplace_back(buf, static_cast<size_t>(n));
                    m_received.push_back(std::chrono::steady_clock::now());
                }
            }
        });
    }
    ~NotifySocket() {
        m_quit = true;
        m_reader.join();
        ::close(m_fd);
    }
    // Every message received so far, in order.
    std::vector<std::string> drain() {
        const std::lock_guard lock(m_mutex);
        return m_messages;
    }
    // Waits until a message containing `text` came, or `timeout` passed.
    bool wait_for(const std::string& text, std::chrono::seconds timeout) {
        const auto end = std::chrono::steady_clock::now() + timeout;
        while (std::chrono::steady_clock::now() < end) {
            for (const auto& m : drain())
                if (m.find(text) != std::string::npos)
                    return true;
            std::this_thread::sleep_for(std::chrono::milliseconds(50));
        }
        return false;
    }
    const fs::path& path() const { return m_path; }
    // When each message containing `text` came, in seconds since the first message.
    std::vector<double> seconds_of(const std::string& text) {
        const std::lock_guard lock(m_mutex);
        std::vector<double> out;
        for (size_t i = 0; i < m_messages.size(); ++i)
            if (m_messages[i].find(text) != std::string::npos)
                out.push_back(std::chrono::duration<double>(m_received[i] - m_received.front()).count());
        return out;
    }

private:
    fs::path m_path;
    int m_fd = -1;
    std::atomic<bool> m_quit{false};
    std::mutex m_mutex;
    std::vector<std::string> m_messages;
    std::vector<std::chrono::steady_clock::time_point> m_received;
    std::thread m_reader;
};

struct Daemon {
    pid_t pid = -1;
    // `notify` may be empty (no NOTIFY_SOCKET); `env` is added to the child's.
    Daemon(const std::vector<std::string>& args, const fs::path& notify, const fs::path& log, bool watchdog,
           const std::vector<std::pair<std::string, std::string>>& env = {}) {
        pid = ::fork();
        REQUIRE(pid >= 0);
        if (pid == 0) {
            if (!notify.empty())
                ::setenv("NOTIFY_SOCKET", notify.c_str(), 1);
            for (const auto& [name, value] : env)
                ::setenv(name.c_str(), value.c_str(), 1);
            if (watchdog)
                ::setenv("WATCHDOG_USEC", "1000000", 1);
            const int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
            ::dup2(fd, 1);
            ::dup2(fd, 2);
            std::vector<char*> argv;
            std::string exe = CAPWATCH_DAEMON;
            argv.push_back(exe.data());
            std::vector<std::string> copy = args;
            for (auto& a : copy)
                argv.push_back(a.data());
            argv.push_back(nullptr);
            ::execv(exe.c_str(), argv.data());
            ::_exit(127);
        }
    }
    // The exit code, or -1 if it did not exit within `timeout`.
    int wait(std::chrono::seconds timeout) {
        const auto end = std::chrono::steady_clock::now() + timeout;
        while (std::chrono::steady_clock::now() < end) {
            int status = 0;
            if (::waitpid(pid, &status, WNOHANG) == pid) {
                pid = -1;
                return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
            }
            std::this_thread::sleep_for(std::chrono::milliseconds(50));
        }
        return -1;
    }
    ~Daemon() {
        if (pid > 0) {
            ::kill(pid, SIGKILL);
            ::waitpid(pid, nullptr, 0);
        }
    }
};

inline std::string read_file(const fs::path& p) {
    std::ifstream in(p);
    std::stringstream s;
    s << in.rdbuf();
    return s.str();
}

// Writes `body` and a storage section keeping the state in <dir>/<state>,
// with `storage_lines` (indented) added to it.
inline fs::path write_config(const fs::path& dir, const std::string& name, const std::string& body,
                      const std::string& state = "state", const std::string& storage_lines = "") {
    const fs::path file = dir / name;
    std::ofstream(file) << body << "storage:\n  state_dir: '" << (dir / state).string() << "'\n" << storage_lines;
    return file;
}

} // namespace capwatch::testing
