// capwatch replay, mushrooms, history, scans: the growth database from the
// command line.
#include "capwatch/daemon/cli/commands.h"

#include "capwatch/daemon/common/convert.h"
#include "capwatch/daemon/common/growth.h"
#include "capwatch/daemon/common/process_scan.h"
#include "capwatch/daemon/common/scan_store.h"
#include "capwatch/daemon/common/views.h"
#include "capwatch/daemon/common/sim_scan.h"
#include "capwatch/daemon/common/time_text.h"
#include "capwatch/storage/capture_set.h"
#include "capwatch/storage/growth_db.h"
#include "capwatch/storage/scan_export.h"

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <future>

#include <unistd.h>

namespace capwatch::app {
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

fs::path db_path(const Config& config, const std::optional<fs::path>& option) {
    return option ? *option : config.storage.db_file();
}

void progress(bool terminal, size_t done, size_t total, const std::string& line) {
    if (terminal) {
        const int width = 30;
        const int filled = static_cast<int>(width * done / std::max<size_t>(1, total));
        std::printf("\r[%s%s] %zu/%zu %s", std::string(static_cast<size_t>(filled), '#').c_str(),
                    std::string(static_cast<size_t>(width - filled), ' ').c_str(), done, total, line.c_str());
        if (done == total)
            std::printf("\n");
    } else {
        std::printf("%s\n", line.c_str());
    }
    std::fflush(stdout);
}

} // namespace

int run_replay(const Config& base, const ReplayOptions& opt) {
    Config config = base;
    if (opt.depth)
        config.simulator.depth = *opt.depth;
    const storage::CaptureSet set = storage::CaptureSet::open(opt.capture_set);
    const std::vector<std::string> ids = set.scan_ids();
    if (ids.empty())
        throw storage::FormatError((opt.capture_set / "scans").string() + ": the capture set holds no scans");
    // Scans are processed in scan_id order; their times must agree.
    std::vector<storage::ScanInfo> infos;
    for (const std::string& id : ids) {
        infos.push_back(set.read_scan(id));
        if (infos.size() > 1) {
            const auto prev = parse_utc(infos[infos.size() - 2].started_at), cur = parse_utc(infos.back().started_at);
            if (prev && cur && *cur <= *prev)
                throw storage::FormatError((set.scan_dir(id) / "scan.yaml").string() + ": started_at " +
                                           infos.back().started_at + " is not after scan " +
                                           infos[infos.size() - 2].scan_id + "'s " +
                                           infos[infos.size() - 2].started_at + ": the scans are out of order");
        }
    }
    const fs::path db_file = db_path(config, opt.db);
    const fs::path export_root = opt.exports ? *opt.exports : config.storage.export_root();
    std::error_code ec;
    if (db_file.has_parent_path())
        fs::create_directories(db_file.parent_path(), ec);
    storage::GrowthDb db = storage::GrowthDb::open(db_file);

    pipeline::TrackConfig track_config;
    if (opt.track_method && *opt.track_method == "iou")
        track_config.method = pipeline::TrackMethod::IouHungarian;
    pipeline::Tracker tracker = restored_tracker(db, track_config);

    const pipeline::PinholeCamera camera = to_pipeline(set.info().camera);
    const pipeline::BedRegion region = to_pipeline(set.info().bed);
    const bool terminal = ::isatty(STDOUT_FILENO) == 1;
    auto load = [&](size_t k) {
        const auto t0 = Clock::now();
        std::vector<storage::FrameImages> images = load_frames(set, infos[k], opt.threads);
        return std::make_pair(std::move(images), std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
    };
    size_t stored = 0, skipped = 0;
    pipeline::RigSolve last_rig; // the previous scan's, for the rig gate
    std::future<std::pair<std::vector<storage::FrameImages>, double>> next;
    auto first_todo = [&](size_t from) {
        while (from < infos.size() && db.has_scan(infos[from].scan_id))
            ++from;
        return from;
    };
    size_t k = first_todo(0);
    skipped = k;
    if (k < infos.size())
        next = std::async(std::launch::async, load, k);
    const auto t_all = Clock::now();
    while (k < infos.size()) {
        auto [images, load_ms] = next.get();
        const size_t after = first_todo(k + 1);
        skipped += after - (k + 1);
        if (after < infos.size()) // decode the next scan while this one is processed
            next = std::async(std::launch::async, load, after);
        const storage::ScanInfo& info = infos[k];
        const std::vector<pipeline::Frame> frames = to_pipeline_frames(info, std::move(images));
        ProcessedScan p = process_scan(info, frames, camera, region, config, load_ms, &tracker, &last_rig);
        if (!p.geometry_concern.empty())
            spdlog::warn("scan {}: the mosaic's geometry is suspect: {}", info.scan_id, p.geometry_concern);
        const size_t caps = store_processed_scan(db, info, p, config, export_root);
        ++stored;
        char line[200];
        const storage::ScanExport& e = p.exported;
        std::snprintf(line, sizeof line, "scan %s  %3zu caps  %zu events  stitch+segment+track %.0f ms (load %.0f ms)",
                      info.scan_id.c_str(), caps, p.track.events.size(),
                      e.timing("stitch") + e.timing("segment") + e.timing("track"), load_ms);
        if (!opt.quiet)
            progress(terminal, k + 1, infos.size(), line);
        k = after;
    }
    if (!opt.quiet)
        std::printf("replayed %zu scan(s) into %s (%zu already stored); exports in %s; %.1f s\n", stored,
                db_file.string().c_str(), skipped, export_root.string().c_str(),
                std::chrono::duration<double>(Clock::now() - t_all).count());
    return 0;
}

int run_mushrooms(const Config& config, const QueryOptions& opt) {
    const storage::GrowthDb db = storage::GrowthDb::open(db_path(config, opt.db), true);
    const auto rows = db.mushrooms(opt.state);
    Json list = Json::array();
    if (opt.format == OutputFormat::Csv)
        std::printf("%s\n", kMushroomCsvHeader);
    else if (opt.format == OutputFormat::Table)
        std::printf("%6s  %-9s  %-20s  %-20s  %8s  %7s  %8s  %s\n", "id", "state", "first seen", "last seen",
                    "diam mm", "ht mm", "mm/h", "readiness");
    for (const auto& m : rows) {
        const GrowthFigures g = growth_of(db, m.id);
        if (opt.format == OutputFormat::Json)
            list.push_back(mushroom_json(m, g));
        else if (opt.format == OutputFormat::Csv)
            std::printf("%s\n", mushroom_csv(m, g).c_str());
        else
            std::printf("%6d  %-9s  %-20s  %-20s  %8.1f  %7.1f  %8.2f  %s\n", m.id, m.state.c_str(),
                        m.first_seen.c_str(), m.last_seen.c_str(), m.diameter_mm, m.height_mm, g.rate_mm_per_h,
                        g.reason.c_str());
    }
    if (opt.format == OutputFormat::Json)
        std::printf("%s\n", list.dump(2).c_str());
    return 0;
}

int run_harvest(const Config& config, const QueryOptions& opt) {
    const storage::GrowthDb db = storage::GrowthDb::open(db_path(config, opt.db), true);
    const auto ready = harvest_order(db.mushrooms(std::string("ready")));
    if (opt.format == OutputFormat::Json) {
        std::printf("%s\n", harvest_json(ready).dump(2).c_str());
        return 0;
    }
    if (opt.format == OutputFormat::Csv)
        std::printf("%s\n", kHarvestCsvHeader);
    else
        std::printf("%6s  %8s  %8s  %8s  %7s  %s\n", "id", "x mm", "y mm", "diam mm", "ht mm", "last seen");
    for (const auto& m : ready) {
        if (opt.format == OutputFormat::Csv)
            std::printf("%s\n", harvest_csv(m).c_str());
        else
            std::printf("%6d  %8.1f  %8.1f  %8.1f  %7.1f  %s\n", m.id, m.x_mm, m.y_mm, m.diameter_mm, m.height_mm,
                        m.last_seen.c_str());
    }
    if (opt.format == OutputFormat::Table)
        std::printf("%zu ready, in the order along the rail (bed mm)\n", ready.size());
    return 0;
}

int run_history(const Config& config, const QueryOptions& opt) {
    const storage::GrowthDb db = storage::GrowthDb::open(db_path(config, opt.db), true);
    const auto rows = db.history(opt.id);
    if (opt.format == OutputFormat::Json) {
        std::printf("%s\n", history_json(opt.id, rows).dump(2).c_str());
        return 0;
    }
    if (opt.format == OutputFormat::Csv)
        std::printf("%s\n", kHistoryCsvHeader);
    else
        std::printf("%-8s  %-20s  %8s  %8s  %8s  %7s  %7s  %8s\n", "scan", "started", "x mm", "y mm", "diam mm",
                    "ht mm", "area", "flatness");
    for (const auto& o : rows) {
        if (opt.format == OutputFormat::Csv)
            std::printf("%s\n", observation_csv(o).c_str());
        else
            std::printf("%-8s  %-20s  %8.1f  %8.1f  %8.1f  %7.1f  %7.0f  %8.3f\n", o.scan_id.c_str(),
                        o.started_at.c_str(), o.x_mm, o.y_mm, o.diameter_mm, o.height_mm, o.area_mm2, o.flatness);
    }
    if (opt.format == OutputFormat::Table) {
        const GrowthFigures g = growth_of(rows);
        std::printf("growth %.2f mm/h; %s\n", g.rate_mm_per_h, g.reason.c_str());
    }
    return 0;
}

int run_scans(const Config& config, const QueryOptions& opt) {
    const storage::GrowthDb db = storage::GrowthDb::open(db_path(config, opt.db), true);
    const auto rows = db.scans(opt.last);
    if (opt.format == OutputFormat::Json) {
        Json list = Json::array();
        for (const auto& s : rows)
            list.push_back(scan_json(s));
        std::printf("%s\n", list.dump(2).c_str());
        return 0;
    }
    if (opt.format == OutputFormat::Csv)
        std::printf("scan_id,started_at,finished_at,status,frames,mushrooms,reason\n");
    else
        std::printf("%-8s  %-20s  %-8s  %6s  %9s  %s\n", "scan", "started", "status", "frames", "mushrooms", "reason");
    for (const auto& s : rows) {
        if (opt.format == OutputFormat::Csv)
            std::printf("%s,%s,%s,%s,%d,%d,%s\n", s.scan_id.c_str(), s.started_at.c_str(), s.finished_at.c_str(),
                        s.status.c_str(), s.frames, s.mushrooms, storage::csv_field(s.reason).c_str());
        else
            std::printf("%-8s  %-20s  %-8s  %6d  %9d  %s\n", s.scan_id.c_str(), s.started_at.c_str(), s.status.c_str(),
                        s.frames, s.mushrooms, s.reason.c_str());
    }
    return 0;
}

int run_export(const Config& config, const QueryOptions& opt) {
    const storage::GrowthDb db = storage::GrowthDb::open(db_path(config, opt.db), true);
    for (const auto& [name, rows] : db.export_csv(opt.csv_dir))
        std::printf("%-18s %8ld rows\n", (opt.csv_dir / name).string().c_str(), rows);
    return 0;
}

} // namespace capwatch::app
