#include "capwatch/daemon/service/notify.h"

#include <systemd/sd-daemon.h>

namespace capwatch::app {

Notifier::Notifier() {
    uint64_t usec = 0;
    if (sd_watchdog_enabled(0, &usec) > 0)
        m_watchdog = std::chrono::microseconds(usec);
}

void Notifier::send(const std::string& message) { sd_notify(0, message.c_str()); }

void Notifier::ready(const std::string& status) { send("READY=1\nSTATUS=" + status); }

void Notifier::status(const std::string& status) { send("STATUS=" + status); }

void Notifier::stopping(const std::string& status) { send("STOPPING=1\nSTATUS=" + status); }

void Notifier::watchdog() {
    if (!watchdog_enabled())
        return;
    const auto now = std::chrono::steady_clock::now();
    if (now - m_last_ping < m_watchdog / 2)
        return;
    m_last_ping = now;
    send("WATCHDOG=1");
}

} // namespace capwatch::app
