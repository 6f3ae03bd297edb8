#include "capwatch/daemon/service/ordered_worker.h"

#include "capwatch/daemon/common/time_text.h"

#include <spdlog/spdlog.h>

#include <cerrno>
#include <chrono>
#include <cstring>

#include <sys/resource.h>
#include <unistd.h>

namespace capwatch::app {
OrderedWorker::OrderedWorker(OrderedWorkerOptions options) : m_options(options), m_thread([this] { run(); }) {}

OrderedWorker::~OrderedWorker() {
    {
        const std::lock_guard lock(m_mutex);
        m_stopping = true;
    }
    m_changed.notify_all();
    m_thread.join();
}

double OrderedWorker::submit(Job job) {
    const double t0 = steady_clock_s();
    std::unique_lock lock(m_mutex);
    m_changed.wait(lock, [&] { return m_jobs.size() < m_options.capacity; });
    m_jobs.push_back(std::move(job));
    lock.unlock();
    m_changed.notify_all();
    return steady_clock_s() - t0;
}

void OrderedWorker::drain() {
    std::unique_lock lock(m_mutex);
    m_changed.wait(lock, [&] { return m_jobs.empty() && !m_running_job; });
}

size_t OrderedWorker::queued() const {
    const std::lock_guard lock(m_mutex);
    return m_jobs.size();
}

double OrderedWorker::busy_s() const {
    const std::lock_guard lock(m_mutex);
    return m_running_job ? steady_clock_s() - m_job_started_s : 0.0;
}

int OrderedWorker::nice_value() const {
    std::unique_lock lock(m_mutex);
    m_changed.wait(lock, [&] { return m_nice_known; });
    return m_nice;
}

void OrderedWorker::run() {
    // On Linux a nice value belongs to a thread (its tid), so this lowers the
    // worker alone; the scan loop keeps its priority for the rail and camera.
    const pid_t tid = ::gettid();
    errno = 0;
    const int base = ::getpriority(PRIO_PROCESS, static_cast<id_t>(tid));
    if (::setpriority(PRIO_PROCESS, static_cast<id_t>(tid), base + m_options.nice_increment) != 0)
        spdlog::warn("processing thread keeps its priority: setpriority: {}", std::strerror(errno));
    {
        const std::lock_guard lock(m_mutex);
        errno = 0;
        m_nice = ::getpriority(PRIO_PROCESS, static_cast<id_t>(tid));
        m_nice_known = true;
    }
    m_changed.notify_all();

    std::unique_lock lock(m_mutex);
    for (;;) {
        m_changed.wait(lock, [&] { return m_stopping || !m_jobs.empty(); });
        if (m_jobs.empty())
            return; // stopping, and everything queued has run
        Job job = std::move(m_jobs.front());
        m_jobs.pop_front();
        m_running_job = true;
        m_job_started_s = steady_clock_s();
        lock.unlock();
        m_changed.notify_all(); // a place in the queue is free
        try {
            job();
        } catch (const std::exception& e) {
            spdlog::error("processing: {}", e.what());
        }
        lock.lock();
        m_running_job = false;
        m_changed.notify_all();
    }
}

} // namespace capwatch::app
