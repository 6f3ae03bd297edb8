#include "capwatch/storage/crash_point.h"

#include <atomic>
#include <cstdlib>
#include <cstring>
#include <string>

#include <csignal>
#include <unistd.h>

namespace capwatch::storage {

namespace {

struct Target {
    std::string name;
    long nth = 0; // 0: none set
};

Target read_target() {
    Target t;
    const char* env = std::getenv("CAPWATCH_CRASH_AT");
    if (!env)
        return t;
    const char* colon = std::strrchr(env, ':');
    if (!colon)
        return t;
    t.name.assign(env, colon);
    t.nth = std::strtol(colon + 1, nullptr, 10);
    return t;
}

} // namespace

void crash_point(const char* name) {
    static const Target target = read_target();
    static std::atomic<long> passes{0};
    if (target.nth <= 0 || target.name != name)
        return;
    if (passes.fetch_add(1) + 1 == target.nth)
        ::kill(::getpid(), SIGKILL);
}

} // namespace capwatch::storage
