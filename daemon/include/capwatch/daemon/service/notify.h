#pragma once
// The systemd notification protocol (sd_notify through libsystemd): READY
// after the self-test, WATCHDOG pings tied to progress, STATUS lines.
// Without NOTIFY_SOCKET (not run by systemd) every call does nothing.

#include <chrono>
#include <string>

namespace capwatch::app {

class Notifier {
public:
    Notifier();
    void ready(const std::string& status);
    void status(const std::string& status);
    // A ping, sent at most every half watchdog period; call it whenever real
    // progress was made (a stop reached, a frame grabbed, a wait chunk done).
    void watchdog();
    void stopping(const std::string& status);
    bool watchdog_enabled() const { return m_watchdog.count() > 0; }

private:
    void send(const std::string& message);
    std::chrono::microseconds m_watchdog{0};
    std::chrono::steady_clock::time_point m_last_ping{};
};

} // namespace capwatch::app
