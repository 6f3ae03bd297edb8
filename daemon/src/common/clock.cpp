#include "capwatch/daemon/common/clock.h"

#include <sys/timex.h>

namespace capwatch::app {
namespace fs = std::filesystem;

namespace {

std::optional<bool> kernel_says() {
    timex tx{};
    tx.modes = 0; // read only
    const int state = ::adjtimex(&tx);
    if (state == -1)
        return std::nullopt;
    return state != TIME_ERROR && !(tx.status & STA_UNSYNC);
}

} // namespace

std::optional<bool> clock_synchronised(const std::string& method, const fs::path& synced_file) {
    std::error_code ec;
    if (method == "off")
        return std::nullopt;
    if (method == "timesyncd")
        return fs::exists(synced_file, ec);
    if (method == "adjtimex")
        return kernel_says();
    if (fs::is_directory(synced_file.parent_path(), ec))
        return fs::exists(synced_file, ec);
    return kernel_says();
}

} // namespace capwatch::app
