// capwatch-bench: speed and accuracy figures, medians over repeated runs.
// One warm-up, then timed runs; OpenCV is held to one thread so the figures
// are "one core", as the targets are stated.
#include "capwatch/daemon/common/allocator.h"
#include "capwatch/daemon/cli/commands.h"
#include "capwatch/daemon/common/config.h"
#include "capwatch/daemon/common/convert.h"
#include "capwatch/daemon/tools/evaluate.h"
#include "capwatch/daemon/common/growth.h"
#include "capwatch/daemon/service/http_api.h"
#include "capwatch/storage/growth_db.h"
#include "capwatch/storage/scan_export.h"
#include "capwatch/daemon/common/process_scan.h"
#include "capwatch/daemon/common/scan_store.h"
#include "capwatch/daemon/common/time_text.h"
#include "capwatch/daemon/common/sim_scan.h"
#include "capwatch/daemon/tools/generalise.h"
#include "capwatch/daemon/tools/stitch_check.h"
#include "capwatch/drivers/zed_camera.h"
#include "capwatch/sim/rasterizer.h"
#include "capwatch/sim/renderer.h"

#include <CLI/CLI.hpp>
#include <httplib.h>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <numeric>
#include <thread>

#include <fcntl.h>
#include <sys/wait.h>
#include <unistd.h>

using namespace capwatch;
using Clock = std::chrono::steady_clock;

namespace {

double median(std::vector<double> v) {
    if (v.empty())
        return 0.0;
    std::sort(v.begin(), v.end());
    const size_t n = v.size();
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

double percentile(std::vector<double> v, double p) {
    if (v.empty())
        return 0.0;
    std::sort(v.begin(), v.end());
    return v[std::min(v.size() - 1, static_cast<size_t>(p * (v.size() - 1) + 0.5))];
}

std::vector<pipeline::Frame> frames_of(const app::SimulatedScan& scan) {
    std::vector<pipeline::Frame> frames;
    for (const auto& f : scan.frames)
        frames.push_back({f.image.rgb, f.image.depth, f.rail_mm});
    return frames;
}

template <class F>
double time_ms(F&& f) {
    const auto t0 = Clock::now();
    f();
    return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

void report_accuracy(const char* title, const app::StitchAccuracy& a) {
    std::printf("  %-14s pairs within 1 px: %5.1f %% (n=%zu, p99 %.2f px, max %.2f px)\n", title,
                100.0 * a.share_pairs_within(1.0), a.pair_error_px.size(), percentile(a.pair_error_px, 0.99),
                a.pair_error_px.empty() ? 0.0 : *std::max_element(a.pair_error_px.begin(), a.pair_error_px.end()));
    std::printf("  %-14s cap tops within 2 mm of GT centre: %5.1f %% (n=%zu, median %.2f mm, p95 %.2f mm)\n", "",
                100.0 * a.share_caps_within(2.0), a.cap_centre_error_mm.size(), median(a.cap_centre_error_mm),
                percentile(a.cap_centre_error_mm, 0.95));
    cv::Point2d mean_offset(0, 0);
    for (const auto& o : a.cap_centre_offset_mm)
        mean_offset += o / static_cast<double>(std::max<size_t>(1, a.cap_centre_offset_mm.size()));
    std::printf("  %-14s mean cap offset (mosaic - truth): x %+.2f mm, y %+.2f mm\n", "", mean_offset.x, mean_offset.y);
    std::printf("  %-14s height within 3 mm: caps %5.1f %% (n=%ld, %.1f %% unknown), casing %5.1f %% (n=%ld, %.1f %% "
                "unknown)\n",
                "", 100.0 * a.cap_height_share(), a.cap_pixels, 100.0 * a.cap_pixels_unknown / std::max(1L, a.cap_pixels),
                100.0 * a.casing_height_share(), a.casing_pixels,
                100.0 * a.casing_pixels_unknown / std::max(1L, a.casing_pixels));
    std::printf("  %-14s casing 2 mm or more outside cap rims: %5.1f %% within 3 mm, %.2f %% shown cap-bright "
                "(n=%ld)\n",
                "", 100.0 * a.casing_clear_height_share(), 100.0 * a.casing_bright_share(), a.casing_clear_pixels);
}

// Segmentation figures of one method over the bench's scans.
struct SegmentFigures {
    app::EvalSummary accuracy;
    std::vector<double> total_ms;
    std::vector<std::pair<std::string, std::vector<double>>> stage_ms; // in stage order
    std::vector<double> caps;

    void add_stage(const std::string& name, double ms) {
        for (auto& [n, v] : stage_ms)
            if (n == name) {
                v.push_back(ms);
                return;
            }
        stage_ms.push_back({name, {ms}});
    }
};

// Times one segmentation with its stages (the hook reads the clock; the
// pipeline does not).
pipeline::Segmentation timed_segment(const pipeline::Mosaic& mosaic, const pipeline::SegmentConfig& config,
                                     SegmentFigures* figures) {
    auto last = Clock::now();
    const auto t0 = last;
    const pipeline::StageHook hook = [&](std::string_view stage) {
        const auto now = Clock::now();
        if (figures)
            figures->add_stage(std::string(stage), std::chrono::duration<double, std::milli>(now - last).count());
        last = now;
    };
    pipeline::Segmentation seg = pipeline::segment(mosaic.rgb, mosaic.height_mm, mosaic.raster, config, hook);
    if (figures)
        figures->total_ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
    return seg;
}

storage::ScanExport export_of(const pipeline::Mosaic& mosaic, const pipeline::Segmentation& seg,
                              const std::string& scan_id) {
    storage::ScanExport e;
    e.scan_id = scan_id;
    e.raster = app::to_storage(mosaic.raster);
    for (const auto& c : seg.caps)
        e.mushrooms.push_back(app::to_export(c, c.label));
    seg.labels.convertTo(e.labels, CV_16U);
    return e;
}

void report_segmentation(const char* name, const SegmentFigures& f) {
    const auto& a = f.accuracy;
    std::printf("  %-12s F1 %.4f @IoU0.5, %.4f @IoU0.7 | pixels P %.4f R %.4f F1 %.4f | MAE diameter %.2f, "
                "height %.2f, centre %.2f mm | %.0f caps/scan, FP %ld, FN %ld\n",
                name, a.at50.f1(), a.at70.f1(), a.pixels.precision(), a.pixels.recall(), a.pixels.f1(),
                app::EvalSummary::mae(a.diameter_error_mm), app::EvalSummary::mae(a.height_error_mm),
                app::EvalSummary::mae(a.centroid_error_mm), median(f.caps), a.at50.fp, a.at50.fn);
    std::string stages;
    for (const auto& [n, v] : f.stage_ms) {
        char buf[64];
        std::snprintf(buf, sizeof buf, "%s%s %.1f", stages.empty() ? "" : ", ", n.c_str(), median(v));
        stages += buf;
    }
    const double ms = median(f.total_ms);
    constexpr double kPaperPythonMs = 29.0 * 60.0 * 1000.0; // the paper's Python, per mosaic
    constexpr double kYoloByteTrackMs = 115.0;              // YOLOv8-seg + ByteTrack, per image
    std::printf("  %-12s %.1f ms per mosaic on one core (%s); %.0fx faster than the paper's Python (29 min), "
                "%.1fx YOLOv8-seg + ByteTrack (115 ms)\n",
                "", ms, stages.c_str(), kPaperPythonMs / ms, kYoloByteTrackMs / ms);
}

// The growth database at growing sizes: a bed of 300 caps scanned every
// 10 minutes, each mushroom living two days (288 scans).
void bench_database(int max_scans) {
    namespace fs = std::filesystem;
    const fs::path file = fs::temp_directory_path() / ("capwatch-bench-db-" + std::to_string(::getpid()) + ".db");
    for (const char* suffix : {"", "-wal", "-shm"})
        fs::remove(file.string() + suffix);
    storage::GrowthDb db = storage::GrowthDb::open(file);
    constexpr int kCaps = 300, kLife = 288;
    std::printf("growth database (300 caps a scan, 10 min apart, 2-day lives; medians of 20):\n");
    // The API over the same file, as a picker or the page asks it: one
    // keep-alive client, the history of a live mushroom over HTTP.
    app::ApiOptions api_options;
    api_options.port = 0;
    api_options.requests_per_s = 1e6;
    api_options.db_file = file;
    api_options.export_root = fs::temp_directory_path();
    app::ApiServer api(api_options);
    api.start();
    httplib::Client client("127.0.0.1", api.port());
    client.set_keep_alive(true);
    std::printf("  %10s %12s %10s %12s %12s %12s %14s\n", "scans", "observations", "file MB", "insert ms", "history ms",
                "ready ms", "API history ms");
    int stored = 0;
    auto store = [&](int k) {
        storage::ScanRecord rec;
        rec.scan_id = storage::scan_id_of(k);
        rec.started_at = "2025-03-18T08:00:00Z";
        rec.finished_at = rec.started_at;
        rec.started_s = 1742284800.0 + 600.0 * k;
        rec.frames = 17;
        rec.timing_json = "{}";
        std::vector<storage::ObservationRecord> obs(kCaps);
        std::vector<storage::MushroomState> states;
        for (int i = 0; i < kCaps; ++i) {
            const int generation = (k + i * kLife / kCaps) / kLife; // staggered lives
            auto& o = obs[static_cast<size_t>(i)];
            o.mushroom_id = 1 + generation * kCaps + i;
            o.x_mm = i % 20 * 25.0;
            o.y_mm = i / 20 * 60.0;
            o.diameter_mm = 10.0 + 0.12 * ((k + i * kLife / kCaps) % kLife);
            o.feret_mm = o.diameter_mm + 1.0;
            o.height_mm = o.diameter_mm * 0.7;
            o.area_mm2 = 0.785 * o.diameter_mm * o.diameter_mm;
            o.flatness = 0.7;
            std::vector<double> radii;
            for (int sector = 0; sector < 16; ++sector) // a slightly uneven outline, as real ones are
                radii.push_back(0.5 * o.diameter_mm + 0.5 * ((sector * 7 + i) % 5 - 2));
            o.outline = storage::encode_outline(radii);
            states.push_back({o.mushroom_id, o.diameter_mm >= 40.0 ? "ready" : "growing"});
            // A new life in this slot: the last one was picked.
            if ((k + i * kLife / kCaps) % kLife == 0 && generation > 0)
                states.push_back({o.mushroom_id - kCaps, "harvested"});
        }
        db.store_scan(rec, obs, {}, states);
    };
    for (const int target : {1000, 3000, 10000, 30000, 52560}) {
        if (target > max_scans)
            break;
        while (stored < target - 20)
            store(++stored);
        std::vector<double> insert_ms, history_ms, ready_ms, api_ms;
        while (stored < target)
            insert_ms.push_back(time_ms([&] { store(++stored); }));
        for (int r = 0; r < 20; ++r) {
            const int i = (r * 37) % kCaps; // a mushroom alive now, with a history of up to 2 days
            const int id = 1 + ((stored + i * kLife / kCaps) / kLife) * kCaps + i;
            history_ms.push_back(time_ms([&] { (void)app::growth_of(db.history(id)); }));
            ready_ms.push_back(time_ms([&] { (void)db.mushrooms(std::string("ready")); }));
            const std::string path = "/api/v1/mushrooms/" + std::to_string(id) + "/history";
            api_ms.push_back(time_ms([&] {
                const auto reply = client.Get(path);
                if (!reply || reply->status != 200)
                    throw std::runtime_error("bench: GET " + path + " failed");
            }));
        }
        const double mb = static_cast<double>(fs::file_size(file) + (fs::exists(file.string() + "-wal")
                                                                          ? fs::file_size(file.string() + "-wal")
                                                                          : 0)) / 1e6;
        std::printf("  %10d %12ld %10.1f %12.2f %12.3f %12.2f %14.2f\n", stored, db.observation_count(), mb,
                    median(insert_ms), median(history_ms), median(ready_ms), median(api_ms));
        std::fflush(stdout);
    }
    const double per_obs = static_cast<double>(fs::file_size(file)) / static_cast<double>(db.observation_count());
    std::printf("  %.0f bytes per observation: a year (52,560 scans, 15.8 M observations) ~ %.2f GB\n", per_obs,
                per_obs * 52560.0 * kCaps / 1e9);
    for (const char* suffix : {"", "-wal", "-shm"})
        fs::remove(file.string() + suffix);
}

// /proc/<pid>/status fields in kB (VmRSS, VmHWM); -1 when gone.
long proc_status_kb(pid_t pid, const std::string& field) {
    std::ifstream in("/proc/" + std::to_string(pid) + "/status");
    std::string line;
    while (std::getline(in, line))
        if (line.rfind(field + ":", 0) == 0)
            return std::stol(line.substr(field.size() + 1));
    return -1;
}

long open_fds(pid_t pid) {
    std::error_code ec;
    long n = 0;
    for (auto it = std::filesystem::directory_iterator("/proc/" + std::to_string(pid) + "/fd", ec);
         !ec && it != std::filesystem::directory_iterator(); it.increment(ec))
        ++n;
    return ec ? -1 : n;
}

// The real capwatchd on the simulated rig for `cycles` sped-up 10-minute
// slots (a simulated day is 144), sampled from outside once a second: RSS,
// its peak, open file descriptors, and scans stored; then each scan's
// processing time from the database.
void bench_daemon(int cycles) {
    namespace fs = std::filesystem;
    const fs::path exe = fs::read_symlink("/proc/self/exe").parent_path() / "capwatchd";
    const fs::path dir = fs::temp_directory_path() / ("capwatch-bench-daemon-" + std::to_string(::getpid()));
    fs::create_directories(dir);
    const fs::path config = dir / "bench.yaml", log = dir / "capwatchd.log";
    std::ofstream(config) << "rail:\n  sim_speedup: 100.0\n  settle_s: 0.05\nlight:\n  warmup_s: 0.0\n"
                             "schedule:\n  interval_min: 0.1\nsimulator:\n  start_h: 30.0\n  bed_time_scale: 100.0\n"
                             "api:\n  port: 0\nstorage:\n  state_dir: '"
                          << (dir / "state").string() << "'\n";
    const pid_t pid = ::fork();
    if (pid == 0) {
        const int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
        ::dup2(fd, 1);
        ::dup2(fd, 2);
        const std::string n = std::to_string(cycles);
        ::execl(exe.c_str(), exe.c_str(), "--config", config.c_str(), "--cycles", n.c_str(), static_cast<char*>(nullptr));
        ::_exit(127);
    }
    struct Sample {
        long rss_kb, hwm_kb, fds, scans;
    };
    std::vector<Sample> samples;
    const auto t0 = Clock::now();
    int status = 0;
    std::printf("capwatchd on the simulated rig, %d cycles (6 s slots, 10 bed minutes each; log %s):\n", cycles,
                log.c_str());
    std::fflush(stdout);
    while (::waitpid(pid, &status, WNOHANG) == 0) {
        Sample smp{proc_status_kb(pid, "VmRSS"), proc_status_kb(pid, "VmHWM"), open_fds(pid), 0};
        try {
            for (const auto& [outcome, n] : storage::GrowthDb::open(dir / "state" / "growth.db", true).counts("scans"))
                smp.scans += static_cast<long>(n);
        } catch (const std::exception&) {
            smp.scans = 0; // not created yet
        }
        if (smp.rss_kb > 0)
            samples.push_back(smp);
        std::this_thread::sleep_for(std::chrono::seconds(1));
    }
    const double wall_s = std::chrono::duration<double>(Clock::now() - t0).count();
    const storage::GrowthDb db = storage::GrowthDb::open(dir / "state" / "growth.db", true);
    const auto scans = db.scans();
    // Each scan's processing time as its export's scan.json gives it:
    // stitch + segment + track + store (export images and the transaction).
    std::vector<double> total_ms, store_ms;
    long failed = 0;
    for (const auto& sc : scans) {
        failed += sc.status == "failed";
        if (sc.status == "failed")
            continue;
        try {
            const storage::ScanExport e = storage::read_scan_export(dir / "state" / "exports" / sc.scan_id);
            total_ms.push_back(e.timing("total"));
            store_ms.push_back(e.timing("store"));
        } catch (const std::exception& ex) {
            std::printf("  scan %s: no export to time (%s)\n", sc.scan_id.c_str(), ex.what());
        }
    }
    // RSS swings by a scan's frames within each cycle, so windows of 12
    // scans (two bed hours) are compared: the second and third bed hours
    // against the last two, by their peak and their median.
    long peak_kb = 0;
    for (const Sample& x : samples)
        peak_kb = std::max(peak_kb, x.hwm_kb);
    const auto window = [&](long from_scan, long to_scan) {
        std::vector<double> rss;
        for (const Sample& x : samples)
            if (x.scans >= from_scan && x.scans < to_scan)
                rss.push_back(static_cast<double>(x.rss_kb) / 1024.0);
        return rss;
    };
    const long n = static_cast<long>(scans.size());
    const std::vector<double> early = window(6, 18), late = window(n - 12, n + 1);
    std::printf("  exit %d after %.0f s; %zu of %d scans stored (%ld failed), %zu gaps\n",
                WIFEXITED(status) ? WEXITSTATUS(status) : -1, wall_s, scans.size(), cycles, failed, db.gaps().size());
    std::printf("  peak RSS %.0f MB (VmHWM; target <= 400 MB)\n", peak_kb / 1024.0);
    if (!early.empty() && !late.empty() && n >= 30) {
        const double early_peak = *std::max_element(early.begin(), early.end());
        const double late_peak = *std::max_element(late.begin(), late.end());
        std::printf("  RSS over scans 6-17 (bed hours 1-3): peak %.0f MB, median %.0f MB; over the last 12: peak %.0f "
                    "MB (%+.1f %%), median %.0f MB (%+.1f %%); target: growth <= 5 %%\n",
                    early_peak, median(early), late_peak, 100.0 * (late_peak - early_peak) / early_peak, median(late),
                    100.0 * (median(late) - median(early)) / median(early));
        const auto fds = [&](long from_scan, long to_scan) {
            long lo = 1 << 30, hi = 0;
            for (const Sample& x : samples)
                if (x.scans >= from_scan && x.scans < to_scan) {
                    lo = std::min(lo, x.fds);
                    hi = std::max(hi, x.fds);
                }
            return std::make_pair(lo, hi);
        };
        const auto [e_lo, e_hi] = fds(6, 18);
        const auto [l_lo, l_hi] = fds(n - 12, n + 1);
        std::printf("  open file descriptors: %ld-%ld over scans 6-17, %ld-%ld over the last 12\n", e_lo, e_hi, l_lo,
                    l_hi);
    }
    std::printf("  processing per scan (scan.json timing_ms.total: stitch + segment + track + store, on the "
                "low-priority thread): median %.0f ms, p95 %.0f ms, max %.0f ms, over %zu scans; target: median "
                "<= 250 ms\n",
                median(total_ms), percentile(total_ms, 0.95),
                total_ms.empty() ? 0.0 : *std::max_element(total_ms.begin(), total_ms.end()), total_ms.size());
    std::printf("  of which store (export images and the database transaction): median %.0f ms\n", median(store_ms));
    std::error_code ec;
    fs::remove_all(dir, ec);
}

} // namespace

// The zed backend's stereo on a rendered pair (the same setting as its
// test): time per 1280x720 pair, on one core and on all, and the depth's
// median error on casing and caps.
void bench_stereo(int runs) {
    const sim::SimCamera cam;
    sim::BedScenario scenario = sim::scenario_preset("default");
    scenario.seed = 7;
    const sim::BedModel model(scenario);
    const sim::BedRenderer renderer(model, cam);
    const sim::SimScene scene = renderer.prepare(model.state_at(40.0), 1);
    const sim::RenderedFrame left = renderer.render(scene, {0.0, 300.0}, 11);
    const sim::RenderedFrame right = renderer.render(scene, {cam.baseline_mm, 300.0}, 12);
    cv::Mat sbs;
    cv::hconcat(left.rgb, right.rgb, sbs);
    drivers::ZedCalibration calibration;
    for (drivers::ZedEye* eye : {&calibration.left, &calibration.right}) {
        eye->fx = cam.fx;
        eye->fy = cam.fy;
        eye->cx = cam.cx;
        eye->cy = cam.cy;
    }
    calibration.baseline_mm = cam.baseline_mm;
    std::printf("zed stereo depth of one 1280x720 side-by-side pair (SGBM, highlight repair, guided median):\n");
    for (const double fill_mm : {15.0, 0.0}) {
        drivers::StereoOptions options;
        options.specular_fill_radius_mm = fill_mm;
        const drivers::StereoDepth stereo(calibration, cv::Size(cam.width, cam.height), options);
        drivers::StereoDepth::Result result = stereo.compute(sbs); // warm-up
        std::vector<double> one_core, all_cores;
        for (int r = 0; r < runs; ++r) {
            cv::setNumThreads(1);
            one_core.push_back(time_ms([&] { result = stereo.compute(sbs); }));
            cv::setNumThreads(-1); // OpenCV's default: every core
            all_cores.push_back(time_ms([&] { result = stereo.compute(sbs); }));
        }
        std::vector<double> errors;
        for (int y = 0; y < cam.height; ++y)
            for (int x = 0; x < cam.width; ++x) {
                const float z = result.depth_mm(y, x);
                if (sim::is_casing_or_cap(sim::surface_kind(left.surface(y, x))) && std::isfinite(z))
                    errors.push_back(std::abs(z - left.true_z(y, x)));
            }
        std::printf("  highlight repair %s: median %.0f ms on one core, %.0f ms on %u; |error| on casing and caps "
                    "median %.2f mm (target <= 2 mm)\n",
                    fill_mm > 0 ? "on " : "off", median(one_core), median(all_cores),
                    std::max(1u, std::thread::hardware_concurrency()), median(errors));
    }
    cv::setNumThreads(1);
    std::printf("\n");
}

int main(int argc, char** argv) {
    app::keep_scan_buffers();
    CLI::App cli{"capwatch benchmarks"};
    int runs = 9;
    int scans = 4;
    bool full_simulation = false;
    std::vector<std::string> scenarios{"default", "dense"};
    cli.add_option("--runs", runs, "timed runs per figure (after one warm-up)")->check(CLI::Range(1, 1000));
    cli.add_option("--scans", scans, "simulated scans per scenario for the accuracy figures")->check(CLI::Range(1, 100));
    cli.add_option("--scenario", scenarios, "scenarios to measure");
    cli.add_flag("--simulate-128", full_simulation, "also time `capwatch simulate --scans 128` (minutes)");
    int db_scans = 0;
    cli.add_option("--db-scans", db_scans, "also fill a growth database to this many scans (10000: ~1 min)")
        ->check(CLI::Range(0, 1000000));
    int daemon_cycles = 0;
    cli.add_option("--daemon-cycles", daemon_cycles, "also run capwatchd for N sped-up cycles (144: a day, ~15 min)")
        ->check(CLI::Range(0, 100000));
    bool only_daemon = false;
    cli.add_flag("--daemon-only", only_daemon, "only the capwatchd run (and the database, when asked)");
    std::string suite = "speed";
    cli.add_option("--suite", suite, "speed (the figures below) or generalise (issue 15's held-out variants)")
        ->check(CLI::IsMember({"speed", "generalise"}));
    app::GeneraliseOptions generalise;
    cli.add_option("--variant", generalise.only, "generalise: only these variants (names in the README)");
    cli.add_option("--variant-scans", generalise.scans, "generalise: scans a variant")->check(CLI::Range(2, 500));
    cli.add_flag("--keep", generalise.keep, "generalise: keep the capture sets and exports");
    CLI11_PARSE(cli, argc, argv);
    spdlog::set_level(spdlog::level::warn);
    if (suite == "generalise")
        return app::run_generalise(app::default_config(), generalise);

    app::Config config = app::default_config();
    const pipeline::PinholeCamera camera = app::to_pipeline(app::capture_info(config, "").camera);
    const pipeline::BedRegion region = app::to_pipeline(app::capture_info(config, "").bed);

    std::printf("capwatch-bench: medians of %d runs after one warm-up; OpenCV on one thread\n\n", runs);
    if (only_daemon)
        scenarios.clear();
    for (const std::string& name : scenarios) {
        config.simulator.scenario = name;
        // Seed 1001 was used while tuning the stitcher; figures come from one
        // that was not.
        config.simulator.seed = 4242;
        const app::ScanSimulator sim(config, app::scenario_of(config.simulator));
        app::StitchAccuracy ortho_acc, paper_acc;
        std::vector<double> ortho_ms, paper_ms, render_ms;
        SegmentFigures ours, paper_segment;
        cv::Size mosaic_size;
        // End to end as the daemon runs it, frames in memory: stitch,
        // segment, track, then the store (export images and the database
        // transaction), into a scratch database. Each scan follows the scan
        // of 30 minutes before, as in a replay, so the temporal split and
        // re-claim have the work they have in a replay (a tracker that had
        // seen the same scan would give them none).
        namespace fs = std::filesystem;
        const fs::path e2e_dir = fs::temp_directory_path() / ("capwatch-bench-e2e-" + std::to_string(::getpid()));
        fs::create_directories(e2e_dir);
        std::vector<double> e2e_ms, e2e_store_ms, e2e_stitch_ms, e2e_segment_ms, e2e_track_ms;
        int e2e_seq = 0;
        // The next scratch scan's record, 10 minutes after the last.
        const auto next_e2e_info = [&](const std::vector<pipeline::Frame>& scan_frames) {
            storage::ScanInfo info;
            info.scan_id = storage::scan_id_of(++e2e_seq);
            info.started_at = app::utc_text(1.7e9 + 600.0 * e2e_seq);
            for (size_t i = 0; i < scan_frames.size(); ++i)
                info.frames.push_back(
                    storage::frame_info(static_cast<int>(i), scan_frames[i].rail_mm, info.started_at));
            return info;
        };
        {
        storage::GrowthDb e2e_db = storage::GrowthDb::open(e2e_dir / "growth.db");
        const pipeline::SegmentConfig ours_config = app::to_pipeline(config.segment, app::depth_engine(config));
        pipeline::SegmentConfig paper_config = ours_config;
        paper_config.method = pipeline::SegmentMethod::RdGuideNet;
        for (int k = 0; k < scans; ++k) {
            cv::setNumThreads(0);
            app::SimulatedScan scan;
            render_ms.push_back(time_ms([&] { scan = sim.scan(k + 1, 30.0 + 4.0 * k, 0); }));
            // The scan before (not timed), stored, and the tracker that saw
            // it (its ids after the database's, as a restarted daemon's).
            pipeline::Tracker warm_tracker(pipeline::TrackConfig{}, e2e_db.max_mushroom_id() + 1);
            {
                const app::SimulatedScan before = sim.scan(1000 + k, 30.0 + 4.0 * k - 0.5, 0);
                cv::setNumThreads(1);
                const std::vector<pipeline::Frame> before_frames = frames_of(before);
                const storage::ScanInfo info = next_e2e_info(before_frames);
                const app::ProcessedScan p =
                    app::process_scan(info, before_frames, camera, region, config, 0.0, &warm_tracker);
                app::store_processed_scan(e2e_db, info, p, config, e2e_dir / "exports");
            }
            cv::setNumThreads(1);
            const auto frames = frames_of(scan);
            for (int r = 0; r < (k == 0 ? runs : 1); ++r) {
                pipeline::Tracker e2e_tracker = warm_tracker;
                const storage::ScanInfo info = next_e2e_info(frames);
                double store_ms = 0;
                e2e_ms.push_back(time_ms([&] {
                    const app::ProcessedScan p =
                        app::process_scan(info, frames, camera, region, config, 0.0, &e2e_tracker);
                    store_ms = time_ms([&] { app::store_processed_scan(e2e_db, info, p, config, e2e_dir / "exports"); });
                    e2e_stitch_ms.push_back(p.exported.timing("stitch"));
                    e2e_segment_ms.push_back(p.exported.timing("segment"));
                    e2e_track_ms.push_back(p.exported.timing("track"));
                }));
                e2e_store_ms.push_back(store_ms);
            }
            for (const auto method : {pipeline::StitchMethod::Orthographic, pipeline::StitchMethod::RowAppend}) {
                pipeline::StitchConfig sc = app::to_pipeline(config.stitch);
                sc.method = method;
                pipeline::Mosaic mosaic = pipeline::stitch(frames, camera, region, sc); // warm-up
                auto& times = method == pipeline::StitchMethod::Orthographic ? ortho_ms : paper_ms;
                const int n = k == 0 ? runs : 1;
                for (int r = 0; r < n; ++r)
                    times.push_back(time_ms([&] { mosaic = pipeline::stitch(frames, camera, region, sc); }));
                const auto acc = app::check_stitch(sim.model(), scan, mosaic, camera);
                (method == pipeline::StitchMethod::Orthographic ? ortho_acc : paper_acc).add(acc);
                if (method != pipeline::StitchMethod::Orthographic)
                    continue;
                // Both segmentation methods on the orthographic mosaic.
                mosaic_size = mosaic.rgb.size();
                const storage::GroundTruth truth = sim.ground_truth(scan, std::nan(""));
                for (SegmentFigures* f : {&ours, &paper_segment}) {
                    const auto& seg_config = f == &ours ? ours_config : paper_config;
                    pipeline::Segmentation seg = timed_segment(mosaic, seg_config, nullptr); // warm-up
                    for (int r = 0; r < n; ++r)
                        seg = timed_segment(mosaic, seg_config, f);
                    f->caps.push_back(static_cast<double>(seg.caps.size()));
                    f->accuracy.add(app::score_scan(truth, export_of(mosaic, seg, storage::scan_id_of(k + 1))));
                }
            }
        }
        }
        std::error_code ec;
        fs::remove_all(e2e_dir, ec);
        std::printf("scenario %s, seed %lld, %d scans (bed time 30 h + 4 h steps):\n", name.c_str(),
                    config.simulator.seed, scans);
        std::printf("  one scan end to end, frames in memory, one core (stitch + segment + track + store: export "
                    "images and the database transaction): median %.1f ms over %zu (stitch %.1f, segment %.1f, "
                    "track %.1f, store %.1f); target <= 250 ms\n",
                    median(e2e_ms), e2e_ms.size(), median(e2e_stitch_ms), median(e2e_segment_ms),
                    median(e2e_track_ms), median(e2e_store_ms));
        std::printf("  stitch 17 frames 1280x720 RGB-D, one core: orthographic %.1f ms, row-append (paper) %.1f ms "
                    "(median)\n",
                    median(ortho_ms), median(paper_ms));
        std::printf("  simulator: render one 17-frame scan %.0f ms on %u threads (median)\n", median(render_ms),
                    std::max(1u, std::thread::hardware_concurrency()));
        report_accuracy("orthographic", ortho_acc);
        report_accuracy("row-append", paper_acc);
        std::printf("  segmentation of the orthographic mosaic (%dx%d px), scored against the simulator's truth:\n",
                    mosaic_size.width, mosaic_size.height);
        report_segmentation("watershed", ours);
        report_segmentation("rd-guidenet", paper_segment);
        std::printf("\n");
    }

    if (!only_daemon)
        bench_stereo(runs);
    if (db_scans > 0)
        bench_database(db_scans);
    if (daemon_cycles > 0)
        bench_daemon(daemon_cycles);

    if (full_simulation) {
        const auto dir = std::filesystem::temp_directory_path() / ("capwatch-bench-sim-" + std::to_string(::getpid()));
        app::SimulateOptions opt;
        opt.out = dir;
        opt.scans = 128;
        cv::setNumThreads(0);
        const double ms = time_ms([&] { app::run_simulate(app::default_config(), opt); });
        std::filesystem::remove_all(dir);
        std::printf("\nsimulate 128 scans (the paper's count) to PNG files: %.1f s (target: under 600 s)\n", ms / 1000.0);
    }
    return 0;
}
