#include "capwatch/storage/capture_set.h"

#include "temp_dir.h"

#include <catch2/catch.hpp>
#include <opencv2/imgcodecs.hpp>

#include <fstream>

using namespace capwatch::storage;
using capwatch::testing::TempDir;
using Catch::Matchers::Contains;
namespace fs = std::filesystem;

namespace {

CaptureInfo small_info() {
    CaptureInfo info;
    info.description = "test \"set\"";
    info.camera.width = 64;
    info.camera.height = 48;
    info.camera.cx = 31.5;
    info.camera.cy = 23.5;
    return info;
}

ScanInfo scan_with(int frames, const std::string& id = "000001") {
    ScanInfo s;
    s.scan_id = id;
    s.started_at = "2025-03-18T08:00:00Z";
    for (int i = 0; i < frames; ++i) {
        FrameInfo f;
        f.index = i;
        f.rail_mm = 60.0 * i;
        f.captured_at = "2025-03-18T08:00:01.250Z";
        f.rgb = (i < 10 ? "0" : "") + std::to_string(i) + ".rgb.png";
        f.depth = (i < 10 ? "0" : "") + std::to_string(i) + ".depth.png";
        s.frames.push_back(f);
    }
    return s;
}

std::vector<FrameImages> images(int frames, int w = 64, int h = 48) {
    std::vector<FrameImages> out;
    for (int i = 0; i < frames; ++i) {
        FrameImages f;
        f.rgb = cv::Mat(h, w, CV_8UC3, cv::Scalar(10 * i, 20, 30));
        f.depth = cv::Mat(h, w, CV_16UC1, cv::Scalar(7490 + i));
        out.push_back(f);
    }
    return out;
}

// A written set with one scan of two frames.
struct WrittenSet {
    TempDir dir{"set"};
    CaptureSet set;
    WrittenSet() : set(make()) {}
    CaptureSet make() {
        const auto w = CaptureSetWriter::create(dir.path(), small_info());
        GroundTruth gt;
        gt.raster = {-290, -150, 1, 1};
        gt.mushrooms.push_back({17, 12.5, 431.0, 38.2, 31.0});
        gt.harvested_ids = {3, 9};
        gt.labels = cv::Mat(20, 30, CV_16UC1, cv::Scalar(0));
        gt.labels.at<uint16_t>(5, 5) = 17;
        w.write_scan(scan_with(2), images(2), gt);
        return CaptureSet::open(dir.path());
    }
    fs::path scan_dir() const { return dir.path() / "scans" / "000001"; }
};

} // namespace

TEST_CASE("A capture set reads back what was written", "[storage][capture]") {
    WrittenSet w;
    CHECK(w.set.info().description == "test \"set\"");
    CHECK(w.set.info().camera.width == 64);
    CHECK(w.set.info().camera.cx == Approx(31.5));
    CHECK(w.set.info().bed.y_max_mm == Approx(1050.0));
    REQUIRE(w.set.scan_ids() == std::vector<std::string>{"000001"});
    const ScanInfo scan = w.set.read_scan("000001");
    REQUIRE(scan.frames.size() == 2);
    CHECK(scan.frames[1].rail_mm == Approx(60.0));
    CHECK(scan.frames[1].captured_at == "2025-03-18T08:00:01.250Z");
    const FrameImages f = w.set.load_frame(scan, 1);
    CHECK(f.rgb.at<cv::Vec3b>(3, 3) == cv::Vec3b(10, 20, 30));
    CHECK(f.depth.at<uint16_t>(3, 3) == 7491);
    REQUIRE(w.set.has_ground_truth("000001"));
    const GroundTruth gt = w.set.read_ground_truth("000001");
    REQUIRE(gt.mushrooms.size() == 1);
    CHECK(gt.mushrooms[0].id == 17);
    CHECK(gt.mushrooms[0].cap_height_mm == Approx(31.0));
    CHECK(gt.harvested_ids == std::vector<int>{3, 9});
    CHECK(gt.labels.at<uint16_t>(5, 5) == 17);
    CHECK(gt.raster.x0_mm == Approx(-290.0));
}

TEST_CASE("Scans are listed in numeric order and staging folders are not scans", "[storage][capture]") {
    TempDir dir("order");
    const auto w = CaptureSetWriter::create(dir.path(), small_info());
    for (const char* id : {"000010", "000002", "1000000"})
        w.write_scan(scan_with(1, id), images(1), std::nullopt);
    fs::create_directories(dir.path() / "scans" / ".000011.partial-1");
    CHECK(CaptureSet::open(dir.path()).scan_ids() == std::vector<std::string>{"000002", "000010", "1000000"});
}

TEST_CASE("A failed scan write leaves no scan and no partial folder", "[storage][capture]") {
    TempDir dir("fail");
    const auto w = CaptureSetWriter::create(dir.path(), small_info());
    auto imgs = images(2);
    imgs[1].depth = cv::Mat(); // cannot be encoded
    CHECK_THROWS_AS(w.write_scan(scan_with(2), imgs, std::nullopt), IoError);
    CHECK(fs::is_empty(dir.path() / "scans"));
    CHECK_THROWS_WITH(CaptureSetWriter::create(dir.path(), small_info()), Contains("already there"));
}

TEST_CASE("A missing frame is refused naming the file", "[storage][capture][bad-input]") {
    WrittenSet w;
    fs::remove(w.scan_dir() / "01.depth.png");
    const ScanInfo scan = w.set.read_scan("000001");
    CHECK_THROWS_WITH(w.set.load_frame(scan, 1), Contains("01.depth.png") && Contains("missing"));
}

TEST_CASE("A truncated PNG is refused naming the file", "[storage][capture][bad-input]") {
    WrittenSet w;
    const fs::path f = w.scan_dir() / "00.rgb.png";
    fs::resize_file(f, fs::file_size(f) / 2);
    const ScanInfo scan = w.set.read_scan("000001");
    CHECK_THROWS_WITH(w.set.load_frame(scan, 0), Contains("00.rgb.png") && Contains("cannot be decoded"));
}

TEST_CASE("An 8-bit depth image is refused", "[storage][capture][bad-input]") {
    WrittenSet w;
    cv::imwrite((w.scan_dir() / "00.depth.png").string(), cv::Mat(48, 64, CV_8UC1, cv::Scalar(9)));
    const ScanInfo scan = w.set.read_scan("000001");
    CHECK_THROWS_WITH(w.set.load_frame(scan, 0),
                      Contains("00.depth.png") && Contains("8-bit unsigned") && Contains("expected 16-bit unsigned"));
}

TEST_CASE("A frame of the wrong size is refused", "[storage][capture][bad-input]") {
    WrittenSet w;
    cv::imwrite((w.scan_dir() / "01.rgb.png").string(), cv::Mat(40, 64, CV_8UC3, cv::Scalar(1, 2, 3)));
    const ScanInfo scan = w.set.read_scan("000001");
    CHECK_THROWS_WITH(w.set.load_frame(scan, 1), Contains("01.rgb.png") && Contains("is 64x40; expected 64x48"));
}

TEST_CASE("scan.yaml fields of the wrong type or out of order are refused", "[storage][capture][bad-input]") {
    WrittenSet w;
    const fs::path yaml = w.scan_dir() / "scan.yaml";
    std::string text;
    {
        std::ifstream in(yaml);
        text.assign(std::istreambuf_iterator<char>(in), {});
    }
    auto rewrite = [&](const std::string& from, const std::string& to) {
        std::string t = text;
        t.replace(t.find(from), from.size(), to);
        std::ofstream(yaml) << t;
    };
    rewrite("rail_mm: 60.0", "rail_mm: sixty");
    CHECK_THROWS_WITH(w.set.read_scan("000001"),
                      Contains("scan.yaml:") && Contains("frames[1].rail_mm") && Contains("'sixty'"));
    rewrite("rail_mm: 60.0", "rail_mm: -5.0");
    CHECK_THROWS_WITH(w.set.read_scan("000001"), Contains("rail order"));
    rewrite("scan_id: \"000001\"", "scan_id: \"000002\"");
    CHECK_THROWS_WITH(w.set.read_scan("000001"), Contains("but the folder is '000001'"));
    rewrite("started_at: \"2025-03-18T08:00:00Z\"", "started_at: \"yesterday\"");
    CHECK_THROWS_WITH(w.set.read_scan("000001"), Contains("started_at") && Contains("ISO 8601"));
    rewrite("rgb: 01.rgb.png", "rgb: ../../capture.yaml");
    CHECK_THROWS_WITH(w.set.read_scan("000001"), Contains("frames[1].rgb"));
}

TEST_CASE("capture.yaml with a wrong format or field is refused", "[storage][capture][bad-input]") {
    WrittenSet w;
    const fs::path yaml = w.dir.path() / "capture.yaml";
    std::ofstream(yaml) << "format: capwatch-capture/2\n";
    CHECK_THROWS_WITH(CaptureSet::open(w.dir.path()), Contains("capture.yaml") && Contains("capwatch-capture/1"));
    std::string good = capture_yaml(small_info());
    good.replace(good.find("fx: 693.0"), 9, "fx: [1]");
    std::ofstream(yaml) << good;
    CHECK_THROWS_WITH(CaptureSet::open(w.dir.path()), Contains("camera.fx") && Contains("a list"));
    fs::remove(yaml);
    CHECK_THROWS_WITH(CaptureSet::open(w.dir.path()), Contains("not a capture set"));
}

TEST_CASE("A scan folder path opens its capture set", "[storage][capture]") {
    WrittenSet w;
    std::string id;
    const CaptureSet set = CaptureSet::open_scan_dir(w.scan_dir(), id);
    CHECK(id == "000001");
    CHECK(set.info().camera.height == 48);
    CHECK_THROWS_WITH(CaptureSet::open_scan_dir(w.dir.path(), id), Contains("not a scan folder"));
}

TEST_CASE("Timestamps and scan ids follow the contract", "[storage][capture]") {
    CHECK(is_utc_timestamp("2025-03-18T08:00:01.250Z"));
    CHECK(is_utc_timestamp("2025-03-18T08:00:01Z"));
    CHECK_FALSE(is_utc_timestamp("2025-03-18 08:00:01"));
    CHECK_FALSE(is_utc_timestamp("2025-03-18T08:00:01+01:00"));
    CHECK(is_scan_id("000001"));
    CHECK_FALSE(is_scan_id("00001a"));
    CHECK(scan_id_of(42) == "000042");
}
