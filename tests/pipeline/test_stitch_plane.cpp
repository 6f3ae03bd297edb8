// The stitcher on a flat textured plane with known rail errors: offsets,
// frame positions, heights and colour are all known exactly.
#include "capwatch/pipeline/stitch.h"

#include "plane_frames.h"

#include <catch2/catch.hpp>

#include <cmath>

using namespace capwatch;
using Catch::Matchers::Contains;

namespace {
cv::Point2d rail_error(int i) { return {0.4 * std::sin(i * 1.3), 0.5 * std::cos(i * 2.1)}; }

const pipeline::BedRegion kRegion{-290.0, 290.0, -150.0, 630.0};

double offset_error_px(const pipeline::Mosaic& m, const testing::PlaneScan& s, const pipeline::PinholeCamera& c) {
    double worst = 0;
    for (size_t i = 0; i < m.pairs.size(); ++i) {
        const cv::Point2d d = s.true_camera_mm[i + 1] - s.true_camera_mm[i];
        const cv::Point2d truth(d.x * c.fx / c.height_mm, d.y * c.fy / c.height_mm);
        worst = std::max(worst, cv::norm(m.pairs[i].offset_px - truth));
    }
    return worst;
}
} // namespace

TEST_CASE("Orthographic stitching measures the rail's real offsets", "[pipeline][stitch]") {
    const auto cam = testing::small_camera();
    const auto scan = testing::plane_scan(cam, 9, 60.0, rail_error);
    const pipeline::Mosaic m = pipeline::stitch(scan.frames, cam, kRegion, testing::small_stitch_config());
    REQUIRE(m.pairs.size() == 8);
    for (const auto& p : m.pairs) {
        CHECK_FALSE(p.fell_back);
        CHECK(p.score > 0.9);
    }
    CHECK(offset_error_px(m, scan, cam) < 0.15);
    const double third_px_mm = cam.height_mm / cam.fx / 3.0;
    SECTION("anchored on the reported positions (no rig solve)") {
        // The solved positions follow the measured steps, anchored on the
        // rail, within a third of a pixel (this camera has 4.3 mm pixels).
        pipeline::StitchConfig cfg = testing::small_stitch_config();
        cfg.self_calibrate = false;
        const pipeline::Mosaic anchored = pipeline::stitch(scan.frames, cam, kRegion, cfg);
        double mean_dx = 0, mean_dy = 0;
        for (size_t i = 0; i < 9; ++i) {
            mean_dx += (anchored.camera_mm[i].x - scan.true_camera_mm[i].x) / 9;
            mean_dy += (anchored.camera_mm[i].y - scan.true_camera_mm[i].y) / 9;
        }
        for (size_t i = 0; i < 9; ++i) {
            CHECK(std::abs(anchored.camera_mm[i].x - scan.true_camera_mm[i].x - mean_dx) < third_px_mm);
            CHECK(std::abs(anchored.camera_mm[i].y - scan.true_camera_mm[i].y - mean_dy) < third_px_mm);
        }
    }
    SECTION("on lines with a free slope (the rig solve)") {
        // The rig solve lets the drift and the rail's scale go free: the
        // positions follow the steps up to a line across the bed and a
        // scale along it, which are what the steps say within their error
        // (this rail's scale is true).
        REQUIRE(m.rig.solved);
        CHECK(m.rig.rail_scale == Approx(1.0).margin(0.002));
        CHECK(std::abs(m.rig.drift_mm_per_m) < 4.0);
        for (size_t i = 0; i + 1 < 9; ++i) {
            const cv::Point2d solved = m.camera_mm[i + 1] - m.camera_mm[i];
            const cv::Point2d truth = scan.true_camera_mm[i + 1] - scan.true_camera_mm[i];
            CHECK(cv::norm(solved - truth) < 2 * third_px_mm);
        }
    }
}

TEST_CASE("The orthographic mosaic is the plane seen from above", "[pipeline][stitch]") {
    const auto cam = testing::small_camera();
    const auto scan = testing::plane_scan(cam, 9, 60.0, rail_error);
    const pipeline::Mosaic m = pipeline::stitch(scan.frames, cam, kRegion, testing::small_stitch_config());
    CHECK(m.raster.width == 145);
    CHECK(m.raster.height == 195);
    CHECK(m.raster.x0_mm == Approx(-290.0));
    CHECK(m.raster.y0_mm == Approx(-150.0));
    int known = 0, flat = 0;
    double colour_error = 0;
    for (int r = 0; r < m.raster.height; ++r)
        for (int c = 0; c < m.raster.width; ++c) {
            const float h = m.height_mm.at<float>(r, c);
            known += std::isfinite(h);
            flat += std::abs(h) < 0.5f;
            colour_error += std::abs(m.rgb.at<cv::Vec3b>(r, c)[1] -
                                     std::clamp(testing::plane_texture(m.raster.x_of(c), m.raster.y_of(r)), 0.0, 255.0));
        }
    const int cells = m.raster.width * m.raster.height;
    CHECK(known == cells);
    CHECK(flat > 0.99 * cells);
    // Pixel-scale texture at 4 mm per pixel: a mosaic placed one cell off
    // would differ by tens of gray levels.
    CHECK(colour_error / cells < 12.0);
    const cv::Mat depth = pipeline::mosaic_depth_image(m, cam);
    CHECK(depth.type() == CV_16UC1);
    CHECK(depth.at<uint16_t>(50, 50) == 7490);
}

TEST_CASE("Row-append stitching (the paper's) is exact on a flat bed", "[pipeline][stitch]") {
    const auto cam = testing::small_camera();
    const auto scan = testing::plane_scan(cam, 9, 60.0, rail_error);
    auto cfg = testing::small_stitch_config();
    cfg.method = pipeline::StitchMethod::RowAppend;
    const pipeline::Mosaic m = pipeline::stitch(scan.frames, cam, kRegion, cfg);
    CHECK(m.method == pipeline::StitchMethod::RowAppend);
    CHECK(offset_error_px(m, scan, cam) < 0.25);
    CHECK(m.raster.mm_per_px_x == Approx(cam.height_mm / cam.fx));
    CHECK(m.rgb.size() == m.height_mm.size());
    CHECK(m.raster.width == m.rgb.cols);
}

TEST_CASE("A dark frame falls back to the rail's offset and says so", "[pipeline][stitch][bad-input]") {
    const auto cam = testing::small_camera();
    auto scan = testing::plane_scan(cam, 9, 60.0, rail_error);
    scan.frames[4].rgb.setTo(cv::Scalar::all(0));
    const pipeline::Mosaic m = pipeline::stitch(scan.frames, cam, kRegion, testing::small_stitch_config());
    int fell_back = 0;
    for (size_t i = 0; i < m.pairs.size(); ++i) {
        fell_back += m.pairs[i].fell_back;
        if (m.pairs[i].fell_back) {
            CHECK((i == 3 || i == 4));
            CHECK(m.pairs[i].offset_px.y == Approx(m.pairs[i].predicted_px.y));
            CHECK_FALSE(m.pairs[i].reason.empty());
        }
    }
    CHECK(fell_back >= 1);
    REQUIRE_FALSE(m.warnings.empty());
    CHECK_THAT(m.warnings.front(), Contains("using the rail's offset"));
}

TEST_CASE("No depth at all gives a mosaic with unknown heights, not a crash", "[pipeline][stitch][bad-input]") {
    const auto cam = testing::small_camera();
    auto scan = testing::plane_scan(cam, 5, 60.0, rail_error);
    for (auto& f : scan.frames)
        f.depth.setTo(0);
    const pipeline::Mosaic m = pipeline::stitch(scan.frames, cam, kRegion, testing::small_stitch_config());
    CHECK(cv::countNonZero(m.height_mm == m.height_mm) == 0); // every height NaN
    CHECK(cv::countNonZero(pipeline::mosaic_depth_image(m, cam)) == 0);
    CHECK(m.rgb.rows == m.raster.height);
    bool said = false;
    for (const auto& w : m.warnings)
        said |= w.find("no depth") != std::string::npos;
    CHECK(said);
    for (const auto& p : m.pairs)
        CHECK(p.fell_back);
}

TEST_CASE("One frame stitches to its own view", "[pipeline][stitch]") {
    const auto cam = testing::small_camera();
    const auto scan = testing::plane_scan(cam, 1, 60.0, [](int) { return cv::Point2d(0, 0); });
    const pipeline::Mosaic m = pipeline::stitch(scan.frames, cam, {-200, 200, -100, 100}, testing::small_stitch_config());
    CHECK(m.pairs.empty());
    CHECK(m.camera_mm.size() == 1);
    CHECK(cv::countNonZero(m.height_mm == m.height_mm) == m.raster.width * m.raster.height);
}

TEST_CASE("Frames that break the contract are refused", "[pipeline][stitch][bad-input]") {
    const auto cam = testing::small_camera();
    auto scan = testing::plane_scan(cam, 3, 60.0, [](int) { return cv::Point2d(0, 0); });
    const auto cfg = testing::small_stitch_config();
    CHECK_THROWS_AS(pipeline::stitch({}, cam, kRegion, cfg), std::invalid_argument);
    auto wrong_size = scan.frames;
    wrong_size[1].rgb = cv::Mat(100, 100, CV_8UC3);
    CHECK_THROWS_WITH(pipeline::stitch(wrong_size, cam, kRegion, cfg), Contains("frame 1"));
    auto wrong_type = scan.frames;
    wrong_type[2].depth.convertTo(wrong_type[2].depth, CV_32F);
    CHECK_THROWS_AS(pipeline::stitch(wrong_type, cam, kRegion, cfg), std::invalid_argument);
    auto unordered = scan.frames;
    unordered[2].rail_mm = 10.0;
    CHECK_THROWS_WITH(pipeline::stitch(unordered, cam, kRegion, cfg), Contains("rail order"));
}

// The casing's texture makes the score's peak an ellipse at an angle to the
// axes. Refined one axis at a time through the best row, x moved with y's
// fraction of a cell (0.09 px at a half, on this exact plane), and a
// carriage's drift read short.
TEST_CASE("A step's sub-pixel x does not move with its y fraction", "[pipeline][match]") {
    const pipeline::PinholeCamera cam; // the ZED's 1280 x 720: one cell, one pixel
    // Steps of 55.51, 55.76 and 56.01 px: y falls half, a quarter and none of a cell from whole.
    for (const double spacing_mm : {60.0, 60.27, 60.54}) {
        const auto scan = testing::plane_scan(cam, 5, spacing_mm, [](int) { return cv::Point2d(0, 0); });
        pipeline::StitchConfig cfg;
        cfg.self_calibrate = false;
        const pipeline::Mosaic m = pipeline::stitch(scan.frames, cam, kRegion, cfg);
        REQUIRE(m.pairs.size() == 4);
        for (const auto& p : m.pairs) {
            INFO("spacing " << spacing_mm << " mm: matched x " << p.offset_px.x << " px, y " << p.offset_px.y);
            REQUIRE_FALSE(p.fell_back);
            CHECK(std::abs(p.offset_px.x) < 0.02);
            CHECK(p.offset_px.y == Approx(spacing_mm * cam.fy / cam.height_mm).margin(0.03));
        }
    }
}
