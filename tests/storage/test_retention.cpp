// Retention of the scan folders beside the database: by age, by byte budget,
// and under a free-space floor (raw frames first), never the newest folder,
// never anything that is not a scan folder.
#include "capwatch/storage/retention.h"

#include "temp_dir.h"

#include <catch2/catch.hpp>

#include <fstream>

using namespace capwatch::storage;
using capwatch::testing::TempDir;
namespace fs = std::filesystem;
using namespace std::chrono_literals;

namespace {

const fs::file_time_type kNow = fs::file_time_type::clock::now();

// A scan folder of `bytes` bytes, last written `age` ago.
void scan_folder(const fs::path& root, const std::string& id, size_t bytes, fs::file_time_type::duration age) {
    fs::create_directories(root / id);
    std::ofstream(root / id / "mosaic.png", std::ios::binary) << std::string(bytes, 'x');
    fs::last_write_time(root / id, kNow - age);
}

bool has(const fs::path& root, const std::string& id) { return fs::exists(root / id); }

} // namespace

TEST_CASE("retention: folders past the age limit go, the newest stays, other folders are left alone", "[retention]") {
    TempDir dir("retention");
    const fs::path root = dir / "exports";
    scan_folder(root, "000001", 100, 50h);
    scan_folder(root, "000002", 100, 30h);
    scan_folder(root, "000003", 100, 1h);
    fs::create_directories(root / ".000004.staging");  // being written
    fs::create_directories(root / "notes");            // a person's
    fs::last_write_time(root / "notes", kNow - 100h);
    std::ofstream(dir / "growth.db") << "the database";

    const RetentionReport r = apply_retention({{"exports", root, 24 * 3600.0, 0}}, kNow, {}, 0);
    CHECK_FALSE(has(root, "000001"));
    CHECK_FALSE(has(root, "000002"));
    CHECK(has(root, "000003"));
    CHECK(has(root, ".000004.staging"));
    CHECK(has(root, "notes"));
    CHECK(fs::exists(dir / "growth.db"));
    REQUIRE(r.tiers.size() == 1);
    CHECK(r.tiers[0].removed == 2);
    CHECK(r.tiers[0].removed_bytes == 200);
    CHECK(r.tiers[0].kept == 1);
    CHECK_THAT(r.summary(), Catch::Matchers::Contains("exports: removed 2 scan folder(s)"));

    // Even past every limit, the newest stays.
    scan_folder(root, "000003", 100, 1000h);
    CHECK(apply_retention({{"exports", root, 1.0, 1}}, kNow, {}, 0).tiers[0].removed == 0);
    CHECK(has(root, "000003"));
}

TEST_CASE("retention: over the byte budget the oldest go first, by scan number not by clock", "[retention]") {
    TempDir dir("retention");
    const fs::path root = dir / "raw";
    // Numbers order the scans: 000009 was written under a wrong clock, later.
    scan_folder(root, "000008", 1000, 5h);
    scan_folder(root, "000009", 1000, 9h);
    scan_folder(root, "000010", 1000, 2h);
    scan_folder(root, "000011", 1000, 1h);
    const RetentionReport r = apply_retention({{"raw frames", root, 0, 2500}}, kNow, {}, 0);
    CHECK_FALSE(has(root, "000008"));
    CHECK_FALSE(has(root, "000009"));
    CHECK(has(root, "000010"));
    CHECK(has(root, "000011"));
    CHECK(r.tiers[0].kept_bytes == 2000);
    // Within budget nothing goes.
    CHECK(apply_retention({{"raw frames", root, 0, 2500}}, kNow, {}, 0).summary().empty());
}

TEST_CASE("retention: under the free-space floor raw frames go first, then old exports, never the database", "[retention]") {
    TempDir dir("retention");
    const fs::path raw = dir / "raw", exports = dir / "exports";
    for (int k = 1; k <= 4; ++k) {
        scan_folder(raw, "00000" + std::to_string(k), 1000, 1h);
        scan_folder(exports, "00000" + std::to_string(k), 500, 1h);
    }
    std::ofstream(dir / "growth.db") << "the database";
    // A disk with 1000 bytes free that gains what is removed.
    const auto free_now = [&] {
        return 1000.0 + 4 * 1500.0 - static_cast<double>(folder_bytes(raw) + folder_bytes(exports));
    };
    const std::vector<RetentionTier> tiers = {{"raw frames", raw, 0, 0}, {"exports", exports, 0, 0}};

    // 3000 free needed: two raw folders are enough, no export goes.
    RetentionReport r = apply_retention(tiers, kNow, free_now, 3000);
    CHECK(r.tiers[0].removed == 2);
    CHECK(r.tiers[1].removed == 0);
    CHECK_FALSE(r.free_space_short);
    CHECK(has(raw, "000003"));

    // 5000 free needed: all raw but the newest, then exports oldest first.
    r = apply_retention(tiers, kNow, free_now, 5000);
    CHECK(r.tiers[0].removed == 1);
    CHECK(has(raw, "000004"));
    CHECK(r.tiers[1].removed == 2);
    CHECK_FALSE(has(exports, "000002"));
    CHECK(has(exports, "000003"));
    CHECK(free_now() >= 5000);

    // More than can be freed: each tier keeps its newest, and says so.
    r = apply_retention(tiers, kNow, free_now, 1e9);
    CHECK(r.free_space_short);
    CHECK(has(raw, "000004"));
    CHECK(has(exports, "000004"));
    CHECK(fs::exists(dir / "growth.db"));
    CHECK_THAT(r.summary(), Catch::Matchers::Contains("free space still under the floor"));
}
