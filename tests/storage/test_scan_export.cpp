#include "capwatch/storage/scan_export.h"

#include "temp_dir.h"

#include <catch2/catch.hpp>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include <fstream>
#include <sstream>

using namespace capwatch::storage;
using capwatch::testing::TempDir;
using Catch::Matchers::Contains;
namespace fs = std::filesystem;

namespace {

ScanExport sample_export(const std::string& id = "000007") {
    ScanExport e;
    e.scan_id = id;
    e.started_at = "2025-03-18T08:00:00Z";
    e.raster = {-290.0, -150.0, 2.0, 2.0};
    e.labels = cv::Mat::zeros(30, 40, CV_16UC1);
    e.labels(cv::Rect(5, 5, 6, 6)).setTo(17);
    e.labels(cv::Rect(20, 10, 8, 8)).setTo(300);
    e.mosaic = cv::Mat(30, 40, CV_8UC3, cv::Scalar(40, 60, 90));
    ExportMushroom a;
    a.id = 17;
    a.x_mm = -273.0;
    a.y_mm = -133.0;
    a.cap_diameter_mm = 13.5;
    a.cap_height_mm = 9.25;
    a.area_mm2 = 144.0;
    a.feret_mm = 16.9;
    a.flatness = 0.685;
    a.outline_radius_mm = {6.75, 6.8, 7.04};
    ExportMushroom b = a;
    b.id = 300;
    b.x_mm = -241.0;
    e.mushrooms = {a, b};
    e.timing_ms = {{"load", 12.0}, {"stitch", 150.0}, {"segment", 44.0}, {"track", 0.0}};
    return e;
}

std::string read(const fs::path& p) {
    std::ifstream in(p);
    std::stringstream s;
    s << in.rdbuf();
    return s.str();
}

void rewrite_json(const fs::path& file, const std::function<void(nlohmann::json&)>& change) {
    nlohmann::json j = nlohmann::json::parse(read(file));
    change(j);
    std::ofstream(file) << j.dump(2);
}

} // namespace

TEST_CASE("a scan export is written whole per the contract and reads back", "[storage][export]") {
    TempDir dir("export");
    const ScanExport e = sample_export();
    write_scan_export(dir.path(), e);
    const fs::path scan = dir / "000007";
    for (const char* f : {"labels.png", "scan.json", "mosaic.png", "overlay.jpg"})
        CHECK(fs::is_regular_file(scan / f));
    // No staging folder is left beside it.
    int entries = 0;
    for (const auto& entry : fs::directory_iterator(dir.path()))
        entries += entry.is_directory();
    CHECK(entries == 1);

    const auto j = nlohmann::json::parse(read(scan / "scan.json"));
    CHECK(j["format"] == "capwatch-scan/1");
    CHECK(j["raster"]["mm_per_px_x"] == 2.0);
    CHECK(j["mushrooms"][1]["id"] == 300);
    CHECK(j["mushrooms"][0]["state"] == "growing");
    // store and total are filled in by the writer: total = stitch + segment + track + store.
    const auto& t = j["timing_ms"];
    CHECK(t["store"].get<double>() > 0.0);
    CHECK(t["total"].get<double>() == Approx(194.0 + t["store"].get<double>()).margin(0.01));

    const ScanExport back = read_scan_export(scan, true);
    CHECK(back.scan_id == "000007");
    CHECK(back.mushrooms.size() == 2);
    CHECK(back.mushrooms[0].cap_height_mm == Approx(9.25));
    CHECK(back.mushrooms[0].feret_mm == Approx(16.9));
    CHECK(back.mushrooms[0].outline_radius_mm == std::vector<double>{6.8, 6.8, 7.0}); // kept to 0.1 mm
    CHECK(back.labels.type() == CV_16UC1);
    CHECK(back.labels.at<uint16_t>(12, 22) == 300);
    CHECK(back.mosaic.size() == back.labels.size());
    CHECK(exported_scan_ids(dir.path()) == std::vector<std::string>{"000007"});
}

TEST_CASE("writing an export again replaces the older one", "[storage][export]") {
    TempDir dir("export");
    ScanExport e = sample_export();
    write_scan_export(dir.path(), e);
    e.mushrooms.pop_back();
    write_scan_export(dir.path(), e);
    CHECK(read_scan_export(dir / "000007").mushrooms.size() == 1);
}

TEST_CASE("a broken scan export is refused naming the file and the field", "[storage][export]") {
    TempDir dir("export");
    write_scan_export(dir.path(), sample_export());
    const fs::path scan = dir / "000007";
    const fs::path json = scan / "scan.json";
    const std::string good = read(json);
    auto expect_error = [&](const std::function<void(nlohmann::json&)>& change, const std::string& what) {
        std::ofstream(json) << good;
        rewrite_json(json, change);
        try {
            (void)read_scan_export(scan);
            FAIL("accepted: " << what);
        } catch (const FormatError& e) {
            CHECK_THAT(e.what(), Contains(json.string()));
            CHECK_THAT(e.what(), Contains(what));
        }
    };
    expect_error([](auto& j) { j["format"] = "capwatch-scan/2"; }, "format");
    expect_error([](auto& j) { j["mushrooms"][1].erase("cap_diameter_mm"); }, "mushrooms[1].cap_diameter_mm: missing");
    expect_error([](auto& j) { j["mushrooms"][0]["x_mm"] = "left"; }, "mushrooms[0].x_mm: expected a number");
    expect_error([](auto& j) { j["mushrooms"][1]["id"] = 17; }, "appears twice");
    expect_error([](auto& j) { j["raster"]["mm_per_px_y"] = 0; }, "raster.mm_per_px_y");
    expect_error([](auto& j) { j["scan_id"] = "000008"; }, "does not match its folder");
    expect_error([](auto& j) { j["started_at"] = "yesterday"; }, "started_at");
    expect_error([](auto& j) { j["mushrooms"][0]["outline_radius_mm"][1] = -2; },
                 "mushrooms[0].outline_radius_mm: expected radii");

    std::ofstream(json) << good.substr(0, good.size() / 2);
    CHECK_THROWS_WITH(read_scan_export(scan), Contains("not JSON") && Contains("byte"));

    std::ofstream(json) << good;
    cv::imwrite((scan / "labels.png").string(), cv::Mat(30, 40, CV_8UC3, cv::Scalar(1, 2, 3)));
    CHECK_THROWS_WITH(read_scan_export(scan), Contains("labels.png") && Contains("16-bit unsigned"));
}
