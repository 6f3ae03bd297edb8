// The `capwatch` binary run as a user runs it, in its own process, on a
// small simulated camera (a quarter of the ZED's resolution, same field of
// view) so each case takes about a second.
#include "capwatch/daemon/common/config.h"
#include "small_rig.h"
#include "temp_dir.h"

#include <catch2/catch.hpp>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <cstdlib>
#include <fstream>
#include <map>
#include <sstream>

using capwatch::testing::small_camera_yaml;
using capwatch::testing::TempDir;
using Catch::Matchers::Contains;
namespace fs = std::filesystem;

namespace {

struct Result {
    int exit_code;
    std::string output; // stdout and stderr together
};

Result run_cli(const std::string& args, const fs::path& log) {
    const std::string cmd = std::string(CAPWATCH_CLI) + " " + args + " > '" + log.string() + "' 2>&1";
    const int status = std::system(cmd.c_str());
    std::ifstream in(log);
    std::stringstream text;
    text << in.rdbuf();
    return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, text.str()};
}


struct SimulatedSet {
    TempDir dir{"cli"};
    fs::path config = dir / "small.yaml";
    fs::path set = dir / "set";
    fs::path out = dir / "out";
    fs::path log = dir / "log.txt";
    SimulatedSet() {
        std::ofstream(config) << small_camera_yaml();
        const Result r = run_cli("--config '" + config.string() + "' simulate --out '" + set.string() +
                                     "' --scans 2 --seed 9 --start-h 34",
                                 log);
        INFO(r.output);
        REQUIRE(r.exit_code == 0);
    }
    Result stitch(const std::string& scan = "000001") {
        return run_cli("--config '" + config.string() + "' stitch '" + (set / "scans" / scan).string() + "' --out '" +
                           out.string() + "'",
                       log);
    }
    bool out_is_empty() const { return !fs::exists(out) || fs::is_empty(out); }
};

} // namespace

TEST_CASE("capwatch simulate writes a capture set per the contract", "[cli]") {
    SimulatedSet s;
    const fs::path scan = s.set / "scans" / "000002";
    CHECK(fs::is_regular_file(s.set / "capture.yaml"));
    for (const char* f : {"scan.yaml", "00.rgb.png", "16.depth.png", "gt/labels.png", "gt/gt.yaml"})
        CHECK(fs::is_regular_file(scan / f));
    CHECK_FALSE(fs::exists(s.set / "scans" / "000003"));
    const cv::Mat depth = cv::imread((scan / "05.depth.png").string(), cv::IMREAD_UNCHANGED);
    CHECK(depth.type() == CV_16UC1);
    CHECK(depth.cols == 320);
    const cv::Mat labels = cv::imread((scan / "gt" / "labels.png").string(), cv::IMREAD_UNCHANGED);
    CHECK(labels.type() == CV_16UC1);
    CHECK(labels.cols == 580);
    CHECK(labels.rows == 1200);
    double max_label = 0;
    cv::minMaxLoc(labels, nullptr, &max_label);
    CHECK(max_label > 0);
    std::ifstream yaml(scan / "scan.yaml");
    std::stringstream text;
    text << yaml.rdbuf();
    CHECK_THAT(text.str(), Contains("started_at: \"2025-03-18T08:10:00Z\"") && Contains("rail_mm: 960.0"));
}

TEST_CASE("capwatch simulate's scenario knobs reach the bed", "[cli]") {
    TempDir dir("knobs");
    std::ofstream(dir / "small.yaml") << small_camera_yaml();
    const fs::path log = dir / "log.txt";
    const std::string base = "--config '" + (dir / "small.yaml").string() + "' simulate --scans 1 --start-h 30 ";
    const Result empty = run_cli(base + "--caps 0 --out '" + (dir / "empty").string() + "'", log);
    INFO(empty.output);
    REQUIRE(empty.exit_code == 0);
    CHECK_THAT(empty.output, Contains("0 caps in the flush"));
    std::ifstream gt(dir / "empty" / "scans" / "000001" / "gt" / "gt.yaml");
    std::stringstream text;
    text << gt.rdbuf();
    CHECK_THAT(text.str(), Contains("mushrooms: []"));
    const Result dense = run_cli(base + "--caps 900 --cluster-share 1 --out '" + (dir / "dense").string() + "'", log);
    REQUIRE(dense.exit_code == 0);
    CHECK_THAT(dense.output, Contains("scan 000001"));
    const Result bad = run_cli(base + "--cluster-share 2 --out '" + (dir / "bad").string() + "'", log);
    CHECK(bad.exit_code != 0);
    CHECK_FALSE(fs::exists(dir / "bad"));
    // The rig's knobs reach the frames: the stitcher's rig solve finds the
    // tilt. (On the ZED's full resolution: the small camera's depth is 4x
    // noisier, too noisy for the casing plane; see pipeline/README.md.)
    const Result tilted = run_cli("simulate --scans 1 --start-h 30 --roll-deg 1.0 --pitch-deg -0.5 --out '" +
                                      (dir / "tilted").string() + "'",
                                  log);
    REQUIRE(tilted.exit_code == 0);
    const Result st = run_cli("stitch '" + (dir / "tilted" / "scans" / "000001").string() + "' --out '" +
                                  (dir / "tilted-mosaic").string() + "'",
                              log);
    REQUIRE(st.exit_code == 0);
    std::ifstream in(dir / "tilted-mosaic" / "stitch.json");
    const auto rig = nlohmann::json::parse(in)["rig"];
    INFO(rig.dump());
    CHECK(rig["solved"] == true);
    CHECK(rig["roll_deg"].get<double>() == Approx(1.0).margin(0.15));
    CHECK(rig["pitch_deg"].get<double>() == Approx(-0.5).margin(0.15));
    // Depth from the ZED backend's stereo matcher on a rendered pair: the
    // casing, the commonest depth, reads at the camera's height. On this
    // quarter-size camera one pixel of disparity is 51 mm there, and the
    // matcher's sub-pixel step locks to whole pixels, so the bound is half
    // a pixel of disparity (about 25 mm).
    const Result stereo = run_cli(base + "--depth stereo --out '" + (dir / "stereo").string() + "'", log);
    REQUIRE(stereo.exit_code == 0);
    const cv::Mat sd = cv::imread((dir / "stereo" / "scans" / "000001" / "08.depth.png").string(), cv::IMREAD_UNCHANGED);
    REQUIRE(sd.type() == CV_16UC1);
    std::map<long, long> by_mm; // depth, mm -> pixels
    long known = 0;
    for (int r = 0; r < sd.rows; ++r)
        for (int c = sd.cols / 4; c < 3 * sd.cols / 4; ++c)
            if (const uint16_t d = sd.at<uint16_t>(r, c)) {
                ++known;
                ++by_mm[std::lround(d * 0.1)];
            }
    CHECK(known > sd.rows * sd.cols / 4);
    const auto commonest = std::max_element(by_mm.begin(), by_mm.end(),
                                            [](const auto& a, const auto& b) { return a.second < b.second; });
    REQUIRE(commonest != by_mm.end());
    const auto small = capwatch::app::parse_config(small_camera_yaml(), "small_camera.yaml").camera;
    const double fb = small.fx * small.baseline_mm;
    INFO("commonest depth " << commonest->first << " mm");
    CHECK(fb / static_cast<double>(commonest->first) == Approx(fb / 749.0).margin(0.5));
    const Result too_far = run_cli(base + "--roll-deg 5 --out '" + (dir / "too-far").string() + "'", log);
    CHECK(too_far.exit_code != 0);
    CHECK_FALSE(fs::exists(dir / "too-far"));
}

TEST_CASE("capwatch stitch writes the mosaic, its depth and stitch.json", "[cli]") {
    SimulatedSet s;
    const Result r = s.stitch();
    INFO(r.output);
    REQUIRE(r.exit_code == 0);
    CHECK_THAT(r.output, Contains("stitched scan 000001"));
    const cv::Mat mosaic = cv::imread((s.out / "mosaic.png").string(), cv::IMREAD_UNCHANGED);
    const cv::Mat depth = cv::imread((s.out / "mosaic.depth.png").string(), cv::IMREAD_UNCHANGED);
    CHECK(mosaic.type() == CV_8UC3);
    CHECK(depth.type() == CV_16UC1);
    CHECK(mosaic.size() == depth.size());
    std::ifstream in(s.out / "stitch.json");
    const auto j = nlohmann::json::parse(in);
    CHECK(j["format"] == "capwatch-stitch/1");
    CHECK(j["raster"]["mm_per_px_x"].get<double>() == Approx(4.0));
    CHECK(j["raster"]["width"].get<int>() == mosaic.cols);
    const auto& cov = j["height_coverage"];
    CHECK(cov["measured"].get<double>() + cov["filled"].get<double>() + cov["unknown"].get<double>() ==
          Approx(1.0));
    CHECK(cov["measured"].get<double>() > 0.8);
    REQUIRE(j["pairs"].size() == 16);
    for (const auto& p : j["pairs"]) {
        CHECK(p["offset_px"][1].get<double>() == Approx(13.88).margin(0.5)); // 60 mm at a quarter of 693 px
        CHECK(p.contains("score"));
        CHECK(p.contains("fell_back"));
    }
    // The rig as reported: the solve finds it so (within what this small
    // camera's 4x noisier depth allows), with its residuals.
    const auto& rig = j["rig"];
    INFO(rig.dump());
    CHECK(rig["solved"] == true);
    CHECK(std::abs(rig["roll_deg"].get<double>()) < 0.3);
    CHECK(std::abs(rig["pitch_deg"].get<double>()) < 0.3);
    CHECK(rig["casing_distance_mm"].get<double>() == Approx(749.0).margin(3.0));
    CHECK(rig["residuals"]["plane_samples"].get<int>() > 1000);
    // Mosaic depth is Z in depth units: casing ~749 mm, caps nearer.
    CHECK(depth.at<uint16_t>(depth.rows / 2, 10) > 7000);
    CHECK_FALSE(fs::exists(s.out / ".staging"));
}

TEST_CASE("capwatch stitch refuses bad frames, naming the file, and writes nothing", "[cli][bad-input]") {
    SimulatedSet s;
    const fs::path scan = s.set / "scans" / "000001";
    SECTION("a missing frame") {
        fs::remove(scan / "03.rgb.png");
        const Result r = s.stitch();
        CHECK(r.exit_code == 1);
        CHECK_THAT(r.output, Contains("03.rgb.png") && Contains("missing"));
    }
    SECTION("a truncated PNG") {
        fs::resize_file(scan / "04.depth.png", 100);
        const Result r = s.stitch();
        CHECK(r.exit_code == 1);
        CHECK_THAT(r.output, Contains("04.depth.png") && Contains("cannot be decoded"));
    }
    SECTION("an 8-bit depth image") {
        cv::imwrite((scan / "02.depth.png").string(), cv::Mat(180, 320, CV_8UC1, cv::Scalar(70)));
        const Result r = s.stitch();
        CHECK(r.exit_code == 1);
        CHECK_THAT(r.output, Contains("02.depth.png") && Contains("8-bit"));
    }
    SECTION("a frame of the wrong size") {
        cv::imwrite((scan / "07.rgb.png").string(), cv::Mat(720, 1280, CV_8UC3, cv::Scalar(1, 2, 3)));
        const Result r = s.stitch();
        CHECK(r.exit_code == 1);
        CHECK_THAT(r.output, Contains("07.rgb.png") && Contains("expected 320x180"));
    }
    SECTION("a YAML field of the wrong type") {
        std::ifstream in(scan / "scan.yaml");
        std::stringstream text;
        text << in.rdbuf();
        std::string t = text.str();
        t.replace(t.find("rail_mm: 120.0"), 14, "rail_mm: [120]");
        std::ofstream(scan / "scan.yaml") << t;
        const Result r = s.stitch();
        CHECK(r.exit_code == 1);
        CHECK_THAT(r.output, Contains("scan.yaml:") && Contains("frames[2].rail_mm"));
    }
    CHECK(s.out_is_empty());
}

TEST_CASE("capwatch refuses a bad config and an existing capture set", "[cli][bad-input]") {
    SimulatedSet s;
    std::ofstream(s.dir / "bad.yaml") << "stitch:\n  method: mosaic\n";
    const Result bad = run_cli("--config '" + (s.dir / "bad.yaml").string() + "' stitch '" +
                                   (s.set / "scans" / "000001").string() + "' --out '" + s.out.string() + "'",
                               s.log);
    CHECK(bad.exit_code == 1);
    CHECK_THAT(bad.output, Contains("bad.yaml:2:11") && Contains("stitch.method"));
    CHECK(s.out_is_empty());
    const Result again = run_cli("simulate --out '" + s.set.string() + "' --scans 1", s.log);
    CHECK(again.exit_code == 1);
    CHECK_THAT(again.output, Contains("already there"));
    const Result usage = run_cli("stitch", s.log);
    CHECK(usage.exit_code != 0);
    const Result not_scan = run_cli("stitch '" + s.set.string() + "' --out '" + s.out.string() + "'", s.log);
    CHECK(not_scan.exit_code == 1);
    CHECK_THAT(not_scan.output, Contains("not a scan folder"));
}

TEST_CASE("capwatch segment writes scan exports that capwatch eval scores", "[cli]") {
    SimulatedSet s;
    const std::string cfg = "--config '" + s.config.string() + "' ";
    const Result seg = run_cli(cfg + "segment '" + s.set.string() + "' --out '" + s.out.string() + "'", s.log);
    INFO(seg.output);
    REQUIRE(seg.exit_code == 0);
    for (const char* scan : {"000001", "000002"})
        for (const char* f : {"labels.png", "scan.json", "mosaic.png", "overlay.jpg"})
            CHECK(fs::is_regular_file(s.out / scan / f));
    std::ifstream in(s.out / "000002" / "scan.json");
    const auto j = nlohmann::json::parse(in);
    CHECK(j["format"] == "capwatch-scan/1");
    CHECK(j["scan_id"] == "000002");
    CHECK(j["raster"]["mm_per_px_x"] == 4.0);
    REQUIRE(j["mushrooms"].size() > 20);
    const cv::Mat labels = cv::imread((s.out / "000002" / "labels.png").string(), cv::IMREAD_UNCHANGED);
    CHECK(labels.type() == CV_16UC1);
    double top = 0;
    cv::minMaxLoc(labels, nullptr, &top);
    CHECK(top == j["mushrooms"].back()["id"].get<double>());
    CHECK(j["timing_ms"]["total"].get<double>() > j["timing_ms"]["segment"].get<double>());

    const Result table = run_cli("eval '" + s.set.string() + "' '" + s.out.string() + "'", s.log);
    CHECK(table.exit_code == 0);
    CHECK_THAT(table.output, Contains("detection, IoU >= 0.5") && Contains("pixels (bed region)"));
    // Caps numbered afresh in each scan are not scored as tracks (they
    // would read as a tracker that loses almost every cap), and the centre
    // errors come by ninth of the bed.
    CHECK_THAT(table.output, Contains("tracking: not scored") && !Contains("tracking over"));
    CHECK_THAT(table.output, Contains("cap centre by region") && Contains("worst region: MAE"));
    const Result json = run_cli("eval --json '" + s.set.string() + "' '" + s.out.string() + "'", s.log);
    REQUIRE(json.exit_code == 0);
    const auto e = nlohmann::json::parse(json.output);
    CHECK(e["scans"] == 2);
    // This camera's 4 mm frame pixels are too coarse to segment well (the
    // accuracy targets are asserted on the real camera in
    // test_segment_accuracy); here the figures must add up.
    const auto& d = e["detection_iou50"];
    CHECK(d["tp"].get<long>() + d["fn"].get<long>() == e["gt_caps"].get<long>() - e["ignored_caps"].get<long>());
    CHECK(d["tp"].get<long>() > 0);
    CHECK(e["detection_iou70"]["tp"].get<long>() <= d["tp"].get<long>());
    CHECK(e["matched"].get<long>() == d["tp"].get<long>());
    CHECK(e["pixels"]["f1"].get<double>() > 0.0);
    CHECK(e["per_scan"].size() == 2);
    CHECK_FALSE(e.contains("tracking"));
    REQUIRE(e["centre_by_region"].size() == 9);
    long region_caps = 0;
    for (const auto& cell : e["centre_by_region"])
        region_caps += cell["caps"].get<long>();
    CHECK(region_caps == e["matched"].get<long>());
    CHECK_THAT(seg.output, Contains("coarse"));

    // The paper's method, chosen on the command line.
    const fs::path paper = s.dir / "paper";
    const Result rd = run_cli(cfg + "segment '" + (s.set / "scans" / "000001").string() + "' --out '" +
                                  paper.string() + "' --method rd-guidenet",
                              s.log);
    CHECK(rd.exit_code == 0);
    CHECK_THAT(rd.output, Contains("rd-guidenet"));
    CHECK(fs::is_regular_file(paper / "000001" / "scan.json"));
}

TEST_CASE("capwatch eval refuses exports it cannot score, naming the file", "[cli][bad-input]") {
    SimulatedSet s;
    const Result empty = run_cli("eval '" + s.set.string() + "' '" + s.dir.path().string() + "'", s.log);
    CHECK(empty.exit_code == 1);
    CHECK_THAT(empty.output, Contains("holds no scan exports"));
    const std::string cfg = "--config '" + s.config.string() + "' ";
    REQUIRE(run_cli(cfg + "segment '" + (s.set / "scans" / "000001").string() + "' --out '" + s.out.string() + "'",
                    s.log)
                .exit_code == 0);
    std::ofstream(s.out / "000001" / "scan.json") << "{\"format\": \"capwatch-scan/1\", \"scan_id\": 1}";
    const Result bad = run_cli("eval '" + s.set.string() + "' '" + s.out.string() + "'", s.log);
    CHECK(bad.exit_code == 1);
    CHECK_THAT(bad.output, Contains("000001/scan.json") && Contains("scan_id: expected a string"));
}

TEST_CASE("capwatch eval scores the tracks of a tracker that lost nothing", "[cli]") {
    // Three scans a minute apart, nobody picking: the tracker keeps every
    // cap and its ids stay 1 to N, as per-scan numbering's would. They
    // stay on their caps, which is how eval tells them apart (it once took
    // them for per-scan numbering and scored no tracks).
    TempDir dir{"cli-still"};
    const fs::path set = dir / "set", out = dir / "out", log = dir / "log.txt";
    // (The full camera: on the small test camera's 4 mm pixels some caps
    // are lost and found again, which numbers them past N anyway.)
    REQUIRE(run_cli("simulate --out '" + set.string() + "' --scans 3 --seed 9 --start-h 34 --interval-min 1 "
                    "--no-picking",
                    log)
                .exit_code == 0);
    REQUIRE(run_cli("replay '" + set.string() + "' --db '" + (dir / "growth.db").string() + "' --export '" +
                        out.string() + "'",
                    log)
                .exit_code == 0);
    for (const char* scan : {"000001", "000002", "000003"}) {
        std::ifstream in(out / scan / "scan.json");
        const auto j = nlohmann::json::parse(in);
        std::vector<int> ids;
        for (const auto& m : j["mushrooms"])
            ids.push_back(m["id"].get<int>());
        std::sort(ids.begin(), ids.end());
        REQUIRE(!ids.empty());
        REQUIRE(ids.back() == static_cast<int>(ids.size())); // 1 to N: the case this test is about
    }
    const Result tracks = run_cli("eval '" + set.string() + "' '" + out.string() + "'", log);
    INFO(tracks.output);
    CHECK(tracks.exit_code == 0);
    CHECK_THAT(tracks.output, Contains("tracking over 3 scans") && !Contains("tracking: not scored"));
}

TEST_CASE("capwatch replay fills the growth database once, and mushrooms, history and scans read it", "[cli]") {
    SimulatedSet s;
    const std::string cfg = "--config '" + s.config.string() + "' ";
    const fs::path db = s.dir / "growth.db";
    const std::string where = " --db '" + db.string() + "'";
    const Result r = run_cli(cfg + "replay '" + s.set.string() + "'" + where + " --export '" + s.out.string() + "'",
                             s.log);
    INFO(r.output);
    REQUIRE(r.exit_code == 0);
    CHECK_THAT(r.output, Contains("replayed 2 scan(s)"));
    CHECK(fs::is_regular_file(s.out / "000002" / "scan.json"));
    // Tracked exports: eval scores the tracks.
    const Result tracks = run_cli("eval '" + s.set.string() + "' '" + s.out.string() + "'", s.log);
    CHECK(tracks.exit_code == 0);
    CHECK_THAT(tracks.output, Contains("tracking over 2 scans") && !Contains("tracking: not scored"));
    // Again: nothing is stored twice.
    const Result again = run_cli(cfg + "replay '" + s.set.string() + "'" + where + " --export '" + s.out.string() + "'",
                                 s.log);
    CHECK(again.exit_code == 0);
    CHECK_THAT(again.output, Contains("replayed 0 scan(s)") && Contains("2 already stored"));

    const Result scans = run_cli("scans --json" + where, s.log);
    REQUIRE(scans.exit_code == 0);
    const auto sj = nlohmann::json::parse(scans.output);
    REQUIRE(sj.size() == 2);
    CHECK(sj[1]["scan_id"] == "000002");
    CHECK(sj[1]["timing_ms"]["segment"].get<double>() > 0);
    // Each scan's geometry passed the rig gate, and its export says how it was stitched.
    for (const auto& scan : sj) {
        INFO(scan.dump());
        CHECK(scan["geometry"] == "ok");
        CHECK(scan["geometry_note"] == "");
    }
    std::ifstream stitch_json(s.out / "000002" / "stitch.json");
    CHECK(nlohmann::json::parse(stitch_json)["rig"]["solved"] == true);

    const Result list = run_cli("mushrooms --json" + where, s.log);
    REQUIRE(list.exit_code == 0);
    const auto mj = nlohmann::json::parse(list.output);
    REQUIRE(mj.size() > 10);
    const int id = mj[0]["id"];
    // The export's labels hold the database's ids.
    const cv::Mat labels = cv::imread((s.out / "000001" / "labels.png").string(), cv::IMREAD_UNCHANGED);
    CHECK(cv::countNonZero(labels == id) > 0);

    const Result csv = run_cli("history " + std::to_string(id) + " --csv" + where, s.log);
    REQUIRE(csv.exit_code == 0);
    CHECK(csv.output.rfind("scan_id,started_at,x_mm,y_mm,diameter_mm", 0) == 0);
    // Each observation carries the cap's compact outline, consistent with its size.
    const Result hj = run_cli("history " + std::to_string(id) + " --json" + where, s.log);
    REQUIRE(hj.exit_code == 0);
    const auto obs0 = nlohmann::json::parse(hj.output)["observations"][0];
    const auto radii = obs0["outline_radius_mm"].get<std::vector<double>>();
    REQUIRE(radii.size() == 16);
    std::vector<double> sorted = radii;
    std::sort(sorted.begin(), sorted.end());
    const double d = obs0["diameter_mm"].get<double>();
    CHECK(sorted[8] > 0.3 * d);
    CHECK(sorted[8] < 0.7 * d);
    const Result table = run_cli("mushrooms" + where, s.log);
    CHECK_THAT(table.output, Contains("readiness"));

    // The harvest list: exactly the ready ones, along the rail.
    const Result ready = run_cli("mushrooms --state ready --json" + where, s.log);
    const Result harvest = run_cli("harvest --json" + where, s.log);
    REQUIRE(harvest.exit_code == 0);
    const auto hv = nlohmann::json::parse(harvest.output)["ready"];
    CHECK(hv.size() == nlohmann::json::parse(ready.output).size());
    for (size_t i = 1; i < hv.size(); ++i)
        CHECK(hv[i - 1]["y_mm"].get<double>() <= hv[i]["y_mm"].get<double>());
    const Result harvest_csv = run_cli("harvest --csv" + where, s.log);
    CHECK(harvest_csv.output.rfind("id,x_mm,y_mm,diameter_mm,height_mm,last_seen\n", 0) == 0);
    CHECK(static_cast<size_t>(std::count(harvest_csv.output.begin(), harvest_csv.output.end(), '\n')) == hv.size() + 1);

    const Result unknown = run_cli("history 60000" + where, s.log);
    CHECK(unknown.exit_code == 1);
    CHECK_THAT(unknown.output, Contains("no mushroom 60000"));

    const fs::path csv_dir = s.dir / "csv";
    const Result exported = run_cli("export --csv '" + csv_dir.string() + "'" + where, s.log);
    REQUIRE(exported.exit_code == 0);
    std::ifstream obs(csv_dir / "observations.csv");
    std::string header, first;
    std::getline(obs, header);
    std::getline(obs, first);
    CHECK(header == "mushroom_id,scan_id,started_at,x_mm,y_mm,diameter_mm,feret_mm,height_mm,area_mm2,flatness,"
                    "outline_radius_mm");
    CHECK(std::count(first.begin(), first.end(), ',') == 10);
    // The outline: the same 16 radii as the history gives, space-separated.
    // Find this mushroom's first observation in the CSV.
    std::string row = first;
    while (row.rfind(std::to_string(id) + ",", 0) != 0 && std::getline(obs, row)) {
    }
    REQUIRE(row.rfind(std::to_string(id) + ",", 0) == 0);
    std::istringstream outline(row.substr(row.rfind(',') + 1));
    std::vector<double> csv_radii;
    for (double radius; outline >> radius;)
        csv_radii.push_back(radius);
    REQUIRE(csv_radii.size() == radii.size());
    for (size_t k = 0; k < radii.size(); ++k)
        CHECK(csv_radii[k] == Approx(radii[k]).margin(0.05));
    for (const char* f : {"scans.csv", "mushrooms.csv", "events.csv"})
        CHECK(fs::is_regular_file(csv_dir / f));
}

TEST_CASE("capwatch refuses a database that is not one and scans that run backwards", "[cli][bad-input]") {
    SimulatedSet s;
    const fs::path notes = s.dir / "notes.db";
    std::ofstream(notes) << "not sqlite\n";
    const Result bad = run_cli("mushrooms --db '" + notes.string() + "'", s.log);
    CHECK(bad.exit_code == 1);
    CHECK_THAT(bad.output, Contains("notes.db") && Contains("not a capwatch growth database"));
    CHECK(fs::file_size(notes) == 11); // untouched

    // Scan 2 claims to have started before scan 1.
    const fs::path yaml = s.set / "scans" / "000002" / "scan.yaml";
    std::ifstream in(yaml);
    std::stringstream text;
    text << in.rdbuf();
    std::string t = text.str();
    t.replace(t.find("started_at: \"2025-03-18T08:10:00Z\""), 34, "started_at: \"2025-03-18T07:00:00Z\"");
    std::ofstream(yaml) << t;
    const fs::path db = s.dir / "growth.db";
    const Result back = run_cli("--config '" + s.config.string() + "' replay '" + s.set.string() + "' --db '" +
                                    db.string() + "' --export '" + s.out.string() + "'",
                                s.log);
    CHECK(back.exit_code == 1);
    CHECK_THAT(back.output, Contains("000002/scan.yaml") && Contains("out of order"));
    CHECK_FALSE(fs::exists(db)); // refused before anything was written
}

TEST_CASE("capwatch rail: bring-up commands on the simulated GRBL, and a target it refuses", "[cli][rail]") {
    TempDir dir("cli");
    const fs::path log = dir / "log.txt";
    const fs::path cfg = dir / "fast.yaml";
    std::ofstream(cfg) << "rail:\n  sim_speedup: 50.0\n  settle_s: 0.0\n";
    const std::string c = " --config '" + cfg.string() + "'";
    const Result status = run_cli("rail status" + c, log);
    INFO(status.output);
    CHECK(status.exit_code == 0);
    CHECK_THAT(status.output, Contains("GRBL 1.1h") && Contains("Alarm") && Contains("capwatch rail home"));
    const Result move = run_cli("rail move 420" + c, log);
    CHECK(move.exit_code == 0);
    CHECK_THAT(move.output, Contains("rail: Idle at 420.000 mm, homed"));
    const Result scan = run_cli("rail scan" + c, log);
    CHECK(scan.exit_code == 0);
    CHECK_THAT(scan.output, Contains("stop 16 at 960.0 mm") && Contains("17 stops and park"));
    const Result far = run_cli("rail move 1300" + c, log);
    CHECK(far.exit_code == 1);
    CHECK_THAT(far.output, Contains("outside [0, 1000.0] mm; nothing sent"));
    CHECK(run_cli("rail move" + c, log).exit_code == 2);
}

TEST_CASE("capwatch camera grab: a frame from the sim camera and from a replayed set", "[cli][camera]") {
    SimulatedSet s;
    const fs::path grab = s.dir / "grab";
    const Result sim = run_cli("camera grab --out '" + grab.string() + "' --config '" + s.config.string() + "'", s.log);
    INFO(sim.output);
    REQUIRE(sim.exit_code == 0);
    CHECK_THAT(sim.output, Contains("320x180"));
    CHECK(cv::imread((grab / "depth.png").string(), cv::IMREAD_UNCHANGED).type() == CV_16UC1);

    // Replay: the camera hands out the recorded frame of the stop asked for.
    const fs::path cfg = s.dir / "replay.yaml";
    std::ofstream(cfg) << "camera:\n  backend: replay\n  replay_set: '" << s.set.string()
                       << "'\n  width: 320\n  height: 180\n  fx: 173.25\n  fy: 173.25\n  cx: 159.5\n  cy: 89.5\n";
    const fs::path replayed = s.dir / "replayed";
    const Result rep = run_cli("camera grab --rail-mm 120 --out '" + replayed.string() + "' --config '" + cfg.string() + "'",
                               s.log);
    INFO(rep.output);
    REQUIRE(rep.exit_code == 0);
    const cv::Mat got = cv::imread((replayed / "rgb.png").string());
    const cv::Mat recorded = cv::imread((s.set / "scans" / "000001" / "02.rgb.png").string());
    REQUIRE(got.size() == recorded.size());
    CHECK(cv::norm(got, recorded, cv::NORM_INF) == 0);
    const Result none = run_cli("camera grab --rail-mm 130 --out '" + replayed.string() + "' --config '" + cfg.string() +
                                    "'",
                                s.log);
    CHECK(none.exit_code == 1);
    CHECK_THAT(none.output, Contains("no recorded frame at rail 130"));
}

TEST_CASE("capwatch refuses an unknown command with status 2 and the known ones, --help or not", "[cli][bad-input]") {
    TempDir dir("cli");
    const fs::path log = dir / "log.txt";
    for (const std::string args : {"nosuch", "nosuch --help", "--log-level warn nosuch", "--config nosuch.yaml harvst"}) {
        const Result r = run_cli(args, log);
        INFO(args << ": " << r.output);
        CHECK(r.exit_code == 2);
        CHECK_THAT(r.output, Contains("unknown command") && Contains("simulate") && Contains("harvest") &&
                                 Contains("camera"));
    }
    // A known command after the program's own options still runs.
    const Result ok = run_cli("--log-level warn scans --help", log);
    CHECK(ok.exit_code == 0);
    CHECK_THAT(ok.output, Contains("--last"));
}
