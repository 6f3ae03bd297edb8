#pragma once
// A real Mosquitto broker on a loopback port, for the MQTT tests: started,
// killed (SIGKILL, as a crash) or stopped (SIGTERM) and started again on the
// same port with the same persistence file, so sessions survive a restart
// as they do on a farm's broker. Also a subscriber that collects what
// arrives, reconnecting on its own thread, and a TCP proxy that can drop or
// stall every connection through it.

#include "temp_dir.h"

#include "capwatch/daemon/mqtt/client.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <fstream>
#include <functional>
#include <mutex>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

namespace capwatch::testing {

// A port nothing listens on now (the kernel's pick).
inline int free_port() {
    const int s = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    ::bind(s, reinterpret_cast<sockaddr*>(&a), sizeof a);
    socklen_t n = sizeof a;
    ::getsockname(s, reinterpret_cast<sockaddr*>(&a), &n);
    ::close(s);
    return ntohs(a.sin_port);
}

inline bool port_open(int port) {
    const int s = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_port = htons(static_cast<uint16_t>(port));
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    const bool ok = ::connect(s, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0;
    ::close(s);
    return ok;
}

// Waits until `done` holds, up to `limit_s`; true if it did.
inline bool wait_for(const std::function<bool()>& done, double limit_s) {
    const auto until = std::chrono::steady_clock::now() + std::chrono::duration<double>(limit_s);
    while (std::chrono::steady_clock::now() < until) {
        if (done())
            return true;
        std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    return done();
}

class MosquittoBroker {
public:
    // `extra` goes into the listener's section of mosquitto.conf (TLS, passwords).
    explicit MosquittoBroker(std::string extra = "allow_anonymous true\n", bool start_now = true)
        : m_dir("mosquitto"), m_port(free_port()), m_extra(std::move(extra)) {
        if (start_now)
            start();
    }
    ~MosquittoBroker() { kill(SIGKILL); }
    MosquittoBroker(const MosquittoBroker&) = delete;
    MosquittoBroker& operator=(const MosquittoBroker&) = delete;

    int port() const { return m_port; }
    const TempDir& dir() const { return m_dir; }
    bool running() const { return m_pid > 0; }

    void start() {
        const auto conf = m_dir / "mosquitto.conf";
        // As root, mosquitto drops to its own user, which cannot read this
        // test's files: stay root.
        std::ofstream(conf) << (::geteuid() == 0 ? "user root\n" : "") << "per_listener_settings true\n"
                            << "persistence true\npersistence_location " << m_dir.path().string() << "/\n"
                            << "autosave_interval 1\nautosave_on_changes true\n"
                            << "max_queued_messages 100000\n"
                            << "log_dest file " << (m_dir / "mosquitto.log").string() << "\n"
                            << "listener " << m_port << " 127.0.0.1\n"
                            << m_extra;
        m_pid = ::fork();
        if (m_pid == 0) {
            ::execlp("mosquitto", "mosquitto", "-c", conf.c_str(), static_cast<char*>(nullptr));
            ::_exit(127);
        }
        if (!wait_for([&] { return port_open(m_port) || exited(); }, 20.0) || exited())
            throw std::runtime_error("mosquitto did not start on port " + std::to_string(m_port) + " (see " +
                                     (m_dir / "mosquitto.log").string() + ")");
    }
    // SIGKILL: a crash; SIGTERM: a clean stop that saves the persistence file.
    void kill(int sig) {
        if (m_pid <= 0)
            return;
        ::kill(m_pid, sig);
        int status = 0;
        ::waitpid(m_pid, &status, 0);
        m_pid = -1;
    }

private:
    bool exited() {
        int status = 0;
        if (::waitpid(m_pid, &status, WNOHANG) == m_pid) {
            m_pid = -1;
            return true;
        }
        return false;
    }
    TempDir m_dir;
    int m_port;
    std::string m_extra;
    pid_t m_pid = -1;
};

struct Received {
    std::string topic, payload;
};

// Subscribes with a persistent session and keeps what arrives, in order.
class Subscriber {
public:
    Subscriber(int port, std::string pattern, std::string client_id = "capwatch-test-subscriber",
               app::mqtt::ClientOptions base = {})
        : m_pattern(std::move(pattern)) {
        m_options = std::move(base);
        m_options.port = port;
        m_options.client_id = std::move(client_id);
        m_options.clean_session = false;
        m_options.keepalive_s = 5;
        m_thread = std::thread([this] { run(); });
        if (!wait_for([&] { return subscribed(); }, 20.0)) {
            m_stop = true;
            m_thread.join();
            throw std::runtime_error("the test subscriber could not subscribe");
        }
    }
    ~Subscriber() {
        m_stop = true;
        m_thread.join();
    }
    std::vector<Received> messages() const {
        const std::lock_guard lock(m_mutex);
        return m_messages;
    }
    size_t count() const {
        const std::lock_guard lock(m_mutex);
        return m_messages.size();
    }
    bool subscribed() const { return m_subscribed; }

private:
    void run() {
        while (!m_stop) {
            try {
                auto c = app::mqtt::Connection::open(m_options, 5.0, [this] { return !m_stop.load(); });
                c->on_message([this](const std::string& topic, std::string_view payload) {
                    const std::lock_guard lock(m_mutex);
                    m_messages.push_back({topic, std::string(payload)});
                });
                c->subscribe(m_pattern, 1);
                for (int i = 0; i < 5; ++i)
                    c->poll(20);
                m_subscribed = true;
                while (!m_stop && c->poll(50)) {
                }
                if (m_stop)
                    c->close();
            } catch (const std::exception&) {
                std::this_thread::sleep_for(std::chrono::milliseconds(100));
            }
        }
    }
    std::string m_pattern;
    app::mqtt::ClientOptions m_options;
    std::atomic<bool> m_stop{false}, m_subscribed{false};
    mutable std::mutex m_mutex;
    std::vector<Received> m_messages;
    std::thread m_thread;
};

// A TCP proxy on a loopback port in front of `target_port`. drop() closes
// every connection through it; stall(true) stops forwarding (the sockets
// stay open, as behind a dead NAT entry) and refuses nothing.
class TcpProxy {
public:
    explicit TcpProxy(int target_port) : m_target(target_port) {
        m_listen = ::socket(AF_INET, SOCK_STREAM, 0);
        const int one = 1;
        ::setsockopt(m_listen, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
        sockaddr_in a{};
        a.sin_family = AF_INET;
        a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
        if (::bind(m_listen, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 || ::listen(m_listen, 16) != 0)
            throw std::runtime_error("proxy: cannot listen");
        socklen_t n = sizeof a;
        ::getsockname(m_listen, reinterpret_cast<sockaddr*>(&a), &n);
        m_port = ntohs(a.sin_port);
        m_thread = std::thread([this] { run(); });
    }
    ~TcpProxy() {
        m_stop = true;
        m_thread.join();
        close_all();
        ::close(m_listen);
    }
    int port() const { return m_port; }
    void drop() { m_drop = true; }
    void stall(bool on) { m_stall = on; }
    int connections_made() const { return m_made; }

private:
    struct Pair {
        int client, server;
    };
    void close_all() {
        for (const Pair& p : m_pairs) {
            ::close(p.client);
            ::close(p.server);
        }
        m_pairs.clear();
    }
    void run() {
        char buf[65536];
        while (!m_stop) {
            if (m_drop.exchange(false))
                close_all();
            std::vector<pollfd> fds{{m_listen, POLLIN, 0}};
            if (!m_stall)
                for (const Pair& p : m_pairs) {
                    fds.push_back({p.client, POLLIN, 0});
                    fds.push_back({p.server, POLLIN, 0});
                }
            if (::poll(fds.data(), fds.size(), 20) <= 0)
                continue;
            if (fds[0].revents & POLLIN) {
                const int c = ::accept(m_listen, nullptr, nullptr);
                const int s = ::socket(AF_INET, SOCK_STREAM, 0);
                sockaddr_in a{};
                a.sin_family = AF_INET;
                a.sin_port = htons(static_cast<uint16_t>(m_target));
                a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
                if (c >= 0 && ::connect(s, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0) {
                    m_pairs.push_back({c, s});
                    ++m_made;
                } else {
                    ::close(c);
                    ::close(s);
                }
            }
            std::vector<size_t> dead;
            for (size_t i = 1; i < fds.size(); ++i) {
                if (!(fds[i].revents & (POLLIN | POLLHUP | POLLERR)))
                    continue;
                const Pair& p = m_pairs[(i - 1) / 2];
                const int from = fds[i].fd, to = from == p.client ? p.server : p.client;
                const ssize_t n = ::read(from, buf, sizeof buf);
                if (n <= 0 || ::send(to, buf, static_cast<size_t>(n), MSG_NOSIGNAL) != n)
                    dead.push_back((i - 1) / 2);
            }
            std::sort(dead.begin(), dead.end());
            dead.erase(std::unique(dead.begin(), dead.end()), dead.end());
            for (auto it = dead.rbegin(); it != dead.rend(); ++it) {
                ::close(m_pairs[*it].client);
                ::close(m_pairs[*it].server);
                m_pairs.erase(m_pairs.begin() + static_cast<long>(*it));
            }
        }
    }
    int m_target, m_listen = -1, m_port = 0;
    std::atomic<bool> m_stop{false}, m_drop{false}, m_stall{false};
    std::atomic<int> m_made{0};
    std::vector<Pair> m_pairs; // the proxy thread's
    std::thread m_thread;
};

} // namespace capwatch::testing
