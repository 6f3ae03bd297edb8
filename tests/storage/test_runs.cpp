// The daemon's runs and the gaps between them, and what a process killed
// mid-write leaves in a folder of staged outputs.
#include "capwatch/storage/atomic_dir.h"
#include "capwatch/storage/growth_db.h"

#include "temp_dir.h"

#include <catch2/catch.hpp>

#include <fstream>

using namespace capwatch::storage;
using capwatch::testing::TempDir;
using Catch::Matchers::StartsWith;
namespace fs = std::filesystem;

namespace {

Instant at(double s) {
    char text[32];
    std::snprintf(text, sizeof text, "t+%.0f", s); // any text: the database keeps it as given
    return {s, text};
}

} // namespace

TEST_CASE("runs: the time between two runs is a gap with a start, an end and the reason", "[storage][crash]") {
    TempDir dir("runs");
    auto db = GrowthDb::open(dir / "growth.db");
    const RunStart first = db.begin_run(at(1000), "test");
    CHECK_FALSE(first.downtime); // a new database: nothing before it
    db.mark_alive(first.run_id, at(1030));
    db.mark_alive(first.run_id, at(1010)); // a clock that jumped back moves no mark back
    // Killed: no end_run. The next start's gap begins at the last sign of life.
    const RunStart second = db.begin_run(at(1100), "test");
    REQUIRE(second.downtime);
    CHECK_FALSE(second.previous_stopped_cleanly);
    CHECK(second.downtime->slot_s == 1030);
    CHECK(second.downtime->slot_at == "t+1030");
    CHECK(second.downtime->ended_s == 1100);
    CHECK(second.downtime->ended_at == "t+1100");
    CHECK_THAT(second.downtime->reason, StartsWith("daemon not running (no clean stop"));
    // A clean stop: the gap begins at the stop.
    db.end_run(second.run_id, at(1200));
    const RunStart third = db.begin_run(at(1500), "test");
    REQUIRE(third.downtime);
    CHECK(third.previous_stopped_cleanly);
    CHECK(third.downtime->slot_s == 1200);
    CHECK(third.downtime->reason == "daemon not running (stopped cleanly)");
    // A start with a clock behind the last sign of life (no RTC battery):
    // the gap never ends before it begins.
    db.mark_alive(third.run_id, at(1600));
    const RunStart fourth = db.begin_run(at(50), "test");
    REQUIRE(fourth.downtime);
    CHECK(fourth.downtime->slot_s == 1600);
    CHECK(fourth.downtime->ended_s == 1600);
    // One-slot gaps beside them: no end of their own.
    db.record_gap("t+1700", 1700, "scan 000003 was still running");
    const auto gaps = db.gaps();
    REQUIRE(gaps.size() == 4);
    CHECK(gaps[0].slot_s == 1030);
    CHECK(gaps[0].ended_s == 1100);
    CHECK(gaps[2].ended_s == 1600);
    CHECK(gaps[3].ended_at.empty());
    CHECK(gaps[3].ended_s == gaps[3].slot_s);
}

namespace {

void touch(const fs::path& p) {
    fs::create_directories(p.parent_path());
    std::ofstream(p) << "x";
}

} // namespace

TEST_CASE("recover_staging: a whole staged folder goes into place, the rest is removed, a previous version comes back",
          "[storage][crash]") {
    TempDir dir("staging");
    const fs::path root = dir / "exports";
    touch(root / ".000004.partial-123" / "scan.json");        // committed: finished
    touch(root / ".000005.partial-77" / "mosaic.png");        // not committed: removed
    touch(root / "000006" / "scan.json");                     // in place already
    touch(root / ".000006.partial-9" / "scan.json");          // a replacement whose place is taken: removed
    touch(root / ".000007.partial-5.old" / "scan.json");      // moved aside, its replacement never came
    touch(root / ".000008.partial-6.old" / "scan.json");      // moved aside, replaced: removed
    touch(root / "000008" / "scan.json");
    touch(root / ".staging-42" / "capture.yaml");             // a StagedOutput
    touch(root / ".000003.removing-8" / "mosaic.png");        // retention killed halfway
    touch(root / ".hidden-by-someone" / "keep.txt");          // not ours: left alone
    const StagingRecovery r = recover_staging(root, [](const std::string& name, const fs::path& staged) {
        return name != "000005" && fs::is_regular_file(staged / "scan.json");
    });
    CHECK(r.completed == std::vector<std::string>{"000004"});
    CHECK(r.restored == std::vector<std::string>{"000007"});
    CHECK(r.removed == 5);
    CHECK(fs::is_regular_file(root / "000004" / "scan.json"));
    CHECK_FALSE(fs::exists(root / "000005"));
    CHECK(fs::is_regular_file(root / "000007" / "scan.json"));
    CHECK(fs::is_regular_file(root / ".hidden-by-someone" / "keep.txt"));
    std::vector<std::string> left;
    for (const auto& e : fs::directory_iterator(root))
        left.push_back(e.path().filename().string());
    std::sort(left.begin(), left.end());
    CHECK(left == std::vector<std::string>{".hidden-by-someone", "000004", "000006", "000007", "000008"});
    CHECK(r.summary() == "completed 000004; put back 000007; removed 5 unfinished");
    CHECK(recover_staging(root, {}).summary().empty()); // nothing left to do
}
