#pragma once
// One background thread that runs jobs in the order they were queued, at a
// lower CPU priority than its owner. capwatchd hands each captured scan to
// it, so stitching, segmenting and storing never hold up the rail: the scan
// loop waits only when `capacity` scans are already queued (their frames
// are what bounds memory), and then says for how long.

#include <condition_variable>
#include <deque>
#include <functional>
#include <mutex>
#include <string>
#include <thread>

namespace capwatch::app {

struct OrderedWorkerOptions {
    size_t capacity = 2;     // jobs waiting, beside the one running
    int nice_increment = 10; // added to the owner's nice value (Linux schedules threads apart)
};

class OrderedWorker {
public:
    using Job = std::function<void()>;
    explicit OrderedWorker(OrderedWorkerOptions options = {});
    ~OrderedWorker(); // runs what is queued, then joins
    OrderedWorker(const OrderedWorker&) = delete;
    OrderedWorker& operator=(const OrderedWorker&) = delete;

    // Queues `job`; blocks while `capacity` jobs wait. Returns the seconds it
    // blocked. A job that throws is logged and the next one runs.
    double submit(Job job);
    // Waits until every queued job has run.
    void drain();
    size_t queued() const;
    size_t capacity() const { return m_options.capacity; }
    // How long the running job has run, in seconds; 0 when idle.
    double busy_s() const;
    // The worker thread's nice value (to check the priority it got).
    int nice_value() const;

private:
    void run();

    OrderedWorkerOptions m_options;
    mutable std::mutex m_mutex;
    mutable std::condition_variable m_changed;
    std::deque<Job> m_jobs;
    bool m_running_job = false, m_stopping = false;
    double m_job_started_s = 0;
    int m_nice = 0;
    bool m_nice_known = false;
    std::thread m_thread; // last: starts once the members above exist
};

} // namespace capwatch::app
