#pragma once
// Whether the system clock can be trusted. A Jetson has no RTC battery: it
// boots with the time it last saved, and NTP jumps it forward minutes or
// days later. Scans taken before that are marked (scans.clock_synced = 0),
// and no stored time runs backwards (ScanDaemon clamps to the last one).

#include <filesystem>
#include <optional>
#include <string>

namespace capwatch::app {

// `method`: "timesyncd" reads systemd-timesyncd's flag file (present once
// it has synchronised since boot); "adjtimex" asks the kernel (STA_UNSYNC
// clear: an NTP daemon disciplines the clock); "auto" uses timesyncd's
// file when timesyncd runs (its folder exists), else adjtimex; "off" says
// nothing. Empty: cannot tell.
std::optional<bool> clock_synchronised(const std::string& method, const std::filesystem::path& synced_file);

} // namespace capwatch::app
