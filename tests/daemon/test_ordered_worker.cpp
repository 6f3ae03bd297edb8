// The processing thread capwatchd hands each captured scan to: order, a
// bounded queue that blocks only when full, lower priority, and no job lost
// to an exception or to shutdown.
#include "capwatch/daemon/service/ordered_worker.h"

#include <catch2/catch.hpp>

#include <atomic>
#include <future>
#include <mutex>
#include <vector>

#include <sys/resource.h>
#include <unistd.h>

using capwatch::app::OrderedWorker;
using capwatch::app::OrderedWorkerOptions;

TEST_CASE("worker: jobs run in order on a thread of lower priority", "[worker]") {
    std::mutex m;
    std::vector<int> order;
    const int base = ::getpriority(PRIO_PROCESS, static_cast<id_t>(::gettid()));
    std::thread::id worker_thread;
    {
        OrderedWorker w(OrderedWorkerOptions{8, 10});
        CHECK(w.nice_value() == std::min(19, base + 10));
        for (int i = 0; i < 20; ++i)
            w.submit([&, i] {
                const std::lock_guard lock(m);
                order.push_back(i);
                worker_thread = std::this_thread::get_id();
            });
        w.drain();
        CHECK(w.queued() == 0);
        CHECK(w.busy_s() == 0.0);
    }
    REQUIRE(order.size() == 20);
    for (int i = 0; i < 20; ++i)
        CHECK(order[static_cast<size_t>(i)] == i);
    CHECK(worker_thread != std::this_thread::get_id());
    // The caller's own priority is untouched.
    CHECK(::getpriority(PRIO_PROCESS, static_cast<id_t>(::gettid())) == base);
}

TEST_CASE("worker: submit returns at once while a job runs, and blocks only when the queue is full", "[worker]") {
    std::promise<void> release;
    std::shared_future<void> released = release.get_future().share();
    std::atomic<int> ran{0};
    OrderedWorker w(OrderedWorkerOptions{2, 0});
    std::promise<void> started;
    w.submit([&] {
        started.set_value();
        released.wait();
        ++ran;
    });
    started.get_future().wait();
    CHECK(w.busy_s() > 0.0);
    // Two wait beside the running one without blocking the caller...
    w.submit([&] { ++ran; });
    w.submit([&] { ++ran; });
    CHECK(w.queued() == 2);
    // ...a third waits for room.
    std::atomic<bool> third_queued{false};
    std::thread caller([&] {
        w.submit([&] { ++ran; });
        third_queued = true;
    });
    std::this_thread::sleep_for(std::chrono::milliseconds(150));
    CHECK_FALSE(third_queued);
    CHECK(ran == 0);
    release.set_value();
    caller.join();
    CHECK(third_queued);
    w.drain();
    CHECK(ran == 4);
}

TEST_CASE("worker: a job that throws is logged and the next one runs, and shutdown runs what is queued", "[worker]") {
    std::atomic<int> ran{0};
    {
        OrderedWorker w(OrderedWorkerOptions{4, 0});
        w.submit([] { throw std::runtime_error("a broken scan"); });
        for (int i = 0; i < 3; ++i)
            w.submit([&] {
                std::this_thread::sleep_for(std::chrono::milliseconds(20));
                ++ran;
            });
    } // no drain: the destructor must still run all three
    CHECK(ran == 3);
}
