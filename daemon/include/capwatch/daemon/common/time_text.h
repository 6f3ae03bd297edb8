#pragma once
// ISO 8601 UTC text <-> seconds since the epoch, with milliseconds.

#include <optional>
#include <string>

namespace capwatch::app {

// "2025-03-18T08:00:01.250Z" (milliseconds shown when not whole seconds).
std::string utc_text(double epoch_s);
// Parses "YYYY-MM-DDTHH:MM:SS[.fff]Z"; nullopt if malformed.
std::optional<double> parse_utc(const std::string& text);
// The wall clock now, seconds since the epoch.
double wall_clock_s();
// The monotonic clock now, in seconds (for intervals only).
double steady_clock_s();

} // namespace capwatch::app
