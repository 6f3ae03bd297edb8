// A full disk: a 24 MB tmpfs mounted for the test (it needs CAP_SYS_ADMIN,
// which CI's root has; elsewhere the case says it did not run), and the
// same 24 MB through the small-disk shim, which runs everywhere.
#include "capwatch/storage/capture_set.h"
#include "capwatch/storage/growth_db.h"

#include "daemon_process.h"
#include "temp_dir.h"
#include "tree_bytes.h"

#include <catch2/catch.hpp>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <fstream>

#include <sys/mount.h>

using capwatch::testing::Daemon;
using capwatch::testing::NotifySocket;
using capwatch::testing::read_file;
using capwatch::testing::TempDir;
using capwatch::testing::write_config;
using Catch::Matchers::Contains;
namespace fs = std::filesystem;

namespace {

// A small file system at `dir`: a real tmpfs where the test may mount one
// (CAP_SYS_ADMIN, which CI's root has), and in every case also the
// small-disk shim (tests/shims/small_disk.cpp) preloaded into capwatchd,
// which fakes the same size through statvfs() and ENOSPC.
class SmallFileSystem {
public:
    SmallFileSystem(const fs::path& dir, std::uintmax_t bytes, bool shim) : m_dir(dir), m_bytes(bytes), m_shim(shim) {
        fs::create_directories(dir);
        if (shim)
            return;
        m_mounted =
            ::mount("capwatch-test", dir.c_str(), "tmpfs", 0, ("size=" + std::to_string(bytes)).c_str()) == 0;
        if (!m_mounted)
            m_error = std::strerror(errno);
    }
    ~SmallFileSystem() {
        if (m_mounted)
            ::umount2(m_dir.c_str(), MNT_DETACH);
    }
    SmallFileSystem(const SmallFileSystem&) = delete;
    SmallFileSystem& operator=(const SmallFileSystem&) = delete;
    bool usable() const { return m_shim || m_mounted; }
    const std::string& error() const { return m_error; }
    std::vector<std::pair<std::string, std::string>> env() const {
        if (!m_shim)
            return {};
        return {{"LD_PRELOAD", CAPWATCH_SMALLDISK_SHIM},
                {"CAPWATCH_SMALLDISK_ROOT", m_dir.string()},
                {"CAPWATCH_SMALLDISK_BYTES", std::to_string(m_bytes)},
                {"ASAN_OPTIONS", "verify_asan_link_order=0"}};
    }
    // Another writer takes every free byte but `leave`: the bytes written.
    size_t fill(const fs::path& file, size_t leave = 0) const {
        size_t total = 0;
        if (m_shim) {
            const std::uintmax_t used = capwatch::testing::tree_bytes(m_dir.c_str());
            total = used < m_bytes ? static_cast<size_t>(m_bytes - used) : 0;
            total = total > leave ? total - leave : 0;
            std::ofstream(file, std::ios::binary).close();
            fs::resize_file(file, total); // sparse, but counted whole here
            return total;
        }
        std::FILE* f = std::fopen(file.c_str(), "wb");
        REQUIRE(f);
        const std::vector<char> block(1 << 12, 0);
        while (std::fwrite(block.data(), 1, block.size(), f) == block.size() && std::fflush(f) == 0)
            total += block.size();
        std::fclose(f);
        if (leave > 0) {
            total = total > leave ? total - leave : 0;
            fs::resize_file(file, total);
        }
        return total;
    }

private:
    fs::path m_dir;
    std::uintmax_t m_bytes;
    bool m_shim;
    bool m_mounted = false;
    std::string m_error;
};

size_t count_containing(const std::vector<std::string>& messages, const std::string& text) {
    return static_cast<size_t>(std::count_if(messages.begin(), messages.end(),
                                             [&](const std::string& m) { return m.find(text) != std::string::npos; }));
}

} // namespace

TEST_CASE("capwatchd on a small file system (a tmpfs, and the small-disk shim): raw frames go before the store, a "
          "full disk records each scan as failed with its frames, and it recovers",
          "[cli][daemon][disk]") {
    const bool shim = GENERATE(false, true);
    INFO((shim ? "the small-disk shim" : "a real tmpfs"));
    TempDir dir("disk-full");
    const SmallFileSystem small(dir / "small", 24u << 20, shim);
    if (!small.usable()) {
        WARN("a tmpfs cannot be mounted here (" << small.error()
                                                << "; it needs CAP_SYS_ADMIN): only the shim's case runs");
        return;
    }
    const fs::path state = dir / "small" / "state";
    const std::string rig = capwatch::testing::fast_rig_yaml(200.0) + "schedule:\n  interval_min: 0.01\n";
    {
        // Raw frames, 3.1 MB a scan, fill the 24 MB in a few scans; under
        // the 6 MB floor the oldest go before each store, and every scan is
        // stored whole.
        const fs::path cfg = write_config(dir.path(), "raw.yaml", rig, "small/state",
                                          "  min_free_mb: 6\n  reserve_mb: 1\n  raw_frames:\n    keep: true\n");
        Daemon d({"--config", cfg.string(), "--cycles", "8"}, "", dir / "raw.txt", false, small.env());
        REQUIRE(d.wait(std::chrono::seconds(120)) == 0);
        const std::string log = read_file(dir / "raw.txt");
        INFO(log);
        CHECK_THAT(log, Contains("retention: raw frames: removed"));
        CHECK_THAT(log, !Contains("failed") && !Contains("export not written"));
        CHECK(fs::file_size(state / "reserve") == 1000000);
    }
    // Then without raw frames (the ones kept are removed), and an export
    // budget that keeps only the newest: once the disk fills, nothing is
    // left to free.
    fs::remove_all(state / "raw");
    const fs::path cfg = write_config(dir.path(), "rig.yaml", rig, "small/state",
                                      "  min_free_mb: 6\n  reserve_mb: 1\n  exports:\n    max_mb: 0.001\n");
    NotifySocket sock(dir / "notify.sock");
    Daemon d({"--config", cfg.string(), "--cycles", "30"}, sock.path(), dir / "log.txt", false, small.env());
    REQUIRE(sock.wait_for("last scan 000010", std::chrono::seconds(120)));
    // Something else fills the disk to 2 MB from full: under the floor,
    // with nothing left to free. Scans keep their rows and lose their export.
    const size_t hog_bytes = small.fill(dir / "small" / "hog", 2000000);
    const auto rows_only = [&] {
        for (const auto& s : capwatch::storage::GrowthDb::open(state / "growth.db", true).scans())
            if (s.reason.find("export not written: disk full") != std::string::npos)
                return true;
        return false;
    };
    auto until = std::chrono::steady_clock::now() + std::chrono::seconds(120);
    while (!rows_only() && std::chrono::steady_clock::now() < until)
        std::this_thread::sleep_for(std::chrono::milliseconds(50));
    CHECK(rows_only());
    // Then to the last byte, for three scans.
    small.fill(dir / "small" / "hog2");
    until = std::chrono::steady_clock::now() + std::chrono::seconds(120);
    while (count_containing(sock.drain(), " failed (") < 3 && std::chrono::steady_clock::now() < until)
        std::this_thread::sleep_for(std::chrono::milliseconds(20));
    fs::remove(dir / "small" / "hog");
    fs::remove(dir / "small" / "hog2");
    const int rc = d.wait(std::chrono::seconds(180));
    const std::string log = read_file(dir / "log.txt");
    INFO("the hog took " << hog_bytes << " bytes\n" << log);
    REQUIRE(rc == 0);
    CHECK_THAT(log, Contains("reserve is given up to record scan"));
    CHECK_THAT(log, Contains("free space is back; the 1.0 MB reserve is held again"));
    CHECK_THAT(log, !Contains("could not be recorded"));
    CHECK_THAT(log, Contains("export not written: disk full"));
    const auto db = capwatch::storage::GrowthDb::open(state / "growth.db", true);
    CHECK(db.integrity() == "ok");
    const auto scans = db.scans();
    REQUIRE(scans.size() == 38);
    // Nothing is lost: every captured scan has its row, a failed one with
    // its 17 frames and why.
    size_t failed = 0, ok_after = 0;
    for (size_t i = 0; i < scans.size(); ++i) {
        INFO(scans[i].scan_id << " " << scans[i].status << ": " << scans[i].reason);
        CHECK(scans[i].scan_id == capwatch::storage::scan_id_of(static_cast<long long>(i) + 1));
        CHECK(scans[i].frames == 17);
        if (scans[i].status == "failed") {
            ++failed;
            CHECK_THAT(scans[i].reason, Contains("not stored: ") && Contains("full"));
            ok_after = 0;
        } else {
            ++ok_after;
        }
    }
    CHECK(failed >= 3);
    CHECK(ok_after >= 2); // it recovered by itself
    CHECK(fs::file_size(state / "reserve") == 1000000);
}
