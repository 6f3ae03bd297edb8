#include "capwatch/daemon/common/time_text.h"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <ctime>

namespace capwatch::app {

std::string utc_text(double epoch_s) {
    const double whole = std::floor(epoch_s);
    int ms = static_cast<int>(std::lround((epoch_s - whole) * 1000.0));
    auto t = static_cast<std::time_t>(whole);
    if (ms == 1000) {
        ms = 0;
        ++t;
    }
    std::tm tm{};
    gmtime_r(&t, &tm);
    char buf[96];
    if (ms)
        std::snprintf(buf, sizeof buf, "%04d-%02d-%02dT%02d:%02d:%02d.%03dZ", tm.tm_year + 1900, tm.tm_mon + 1,
                      tm.tm_mday, tm.tm_hour, tm.tm_min, tm.tm_sec, ms);
    else
        std::snprintf(buf, sizeof buf, "%04d-%02d-%02dT%02d:%02d:%02dZ", tm.tm_year + 1900, tm.tm_mon + 1, tm.tm_mday,
                      tm.tm_hour, tm.tm_min, tm.tm_sec);
    return buf;
}

std::optional<double> parse_utc(const std::string& text) {
    std::tm tm{};
    int consumed = 0;
    if (std::sscanf(text.c_str(), "%4d-%2d-%2dT%2d:%2d:%2d%n", &tm.tm_year, &tm.tm_mon, &tm.tm_mday, &tm.tm_hour,
                    &tm.tm_min, &tm.tm_sec, &consumed) != 6)
        return std::nullopt;
    double frac = 0.0;
    std::string rest = text.substr(static_cast<size_t>(consumed));
    if (!rest.empty() && rest[0] == '.') {
        size_t i = 1;
        double scale = 0.1;
        while (i < rest.size() && rest[i] >= '0' && rest[i] <= '9') {
            frac += (rest[i] - '0') * scale;
            scale *= 0.1;
            ++i;
        }
        if (i == 1)
            return std::nullopt;
        rest = rest.substr(i);
    }
    if (rest != "Z" || tm.tm_mon < 1 || tm.tm_mon > 12 || tm.tm_mday < 1 || tm.tm_mday > 31 || tm.tm_hour > 23 ||
        tm.tm_min > 59 || tm.tm_sec > 60)
        return std::nullopt;
    tm.tm_year -= 1900;
    tm.tm_mon -= 1;
    return static_cast<double>(timegm(&tm)) + frac;
}

namespace {

// The test hook for a clock that jumps (tests/integration/test_clock.cpp):
// CAPWATCH_CLOCK_OFFSET_FILE names a file holding seconds to add to the
// system clock, read on every call. It stands where a real RTC or NTP jump
// would, at the edge of the system.
double offset_s() {
    static const char* file = std::getenv("CAPWATCH_CLOCK_OFFSET_FILE");
    if (!file)
        return 0;
    std::FILE* f = std::fopen(file, "r");
    if (!f)
        return 0;
    double v = 0;
    if (std::fscanf(f, "%lf", &v) != 1)
        v = 0;
    std::fclose(f);
    return v;
}

} // namespace

double steady_clock_s() {
    return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

double wall_clock_s() {
    return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count() + offset_s();
}

} // namespace capwatch::app
