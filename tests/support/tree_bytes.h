#pragma once
// The space a folder's files take, counted as a tmpfs counts it: each file
// rounded up to whole 4 KiB pages. Shared by the small-disk shim
// (tests/shims/small_disk.cpp) and the test that drives it, so both see
// the same free space.
#include <cstdint>

#include <ftw.h>
#include <sys/stat.h>

namespace capwatch::testing {

inline constexpr std::uintmax_t kPageBytes = 4096;

inline std::uintmax_t page_rounded(std::uintmax_t bytes) { return (bytes + kPageBytes - 1) / kPageBytes * kPageBytes; }

inline std::uintmax_t tree_bytes(const char* root) {
    static thread_local std::uintmax_t total;
    total = 0;
    ::nftw(
        root,
        [](const char*, const struct stat* st, int type, struct FTW*) {
            if (type == FTW_F && S_ISREG(st->st_mode))
                total += page_rounded(static_cast<std::uintmax_t>(st->st_size));
            return 0;
        },
        32, FTW_PHYS);
    return total;
}

} // namespace capwatch::testing
