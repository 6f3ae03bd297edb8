// correct_shading(): outlines pulled toward the light are put back on the
// depth's, along the rail only, and only when enough free caps agree.
#include "synthetic_bed.h"

#include "capwatch/pipeline/segment.h"

#include <catch2/catch.hpp>

#include <cmath>
#include <limits>

using namespace capwatch::pipeline;
using capwatch::testing::Dome;
using capwatch::testing::render_bed;
using capwatch::testing::SyntheticBed;

namespace {

// `columns` x `rows` free caps 45 mm apart, 24-30 mm wide, rims 8 mm up.
SyntheticBed free_caps(int columns, int rows) {
    SyntheticBed bed;
    bed.width_mm = bed.height_mm = 200;
    for (int j = 0; j < rows; ++j)
        for (int i = 0; i < columns; ++i)
            bed.domes.push_back({30.0 + 45.0 * i, 30.0 + 45.0 * j, 24.0 + 2.0 * ((i + j) % 4), 18.0, 8.0});
    return bed;
}

// The labels as a light at -y draws them: every outline `px` toward -y.
cv::Mat1i pulled_toward_minus_y(const cv::Mat& truth, int px) {
    const cv::Mat1i t = truth;
    cv::Mat1i out = cv::Mat1i::zeros(t.size());
    for (int y = 0; y + px < t.rows; ++y)
        for (int x = 0; x < t.cols; ++x)
            out(y, x) = t(y + px, x);
    return out;
}

Segmentation segmentation_of(const cv::Mat1i& labels, const cv::Mat& height, const Raster& raster) {
    Segmentation seg;
    seg.labels = labels;
    seg.height = height;
    seg.caps = measure_caps(seg.labels, seg.height, raster);
    return seg;
}

} // namespace

TEST_CASE("shading: outlines pulled toward the light move back onto the depth's, along the rail", "[segment]") {
    const SyntheticBed bed = free_caps(4, 4);
    const auto m = render_bed(bed);
    const cv::Mat no_fill = cv::Mat::zeros(m.height.size(), CV_8U);

    SECTION("a 1 mm pull is measured and taken out of every centre") {
        Segmentation seg = segmentation_of(pulled_toward_minus_y(m.truth, 1), m.height, m.raster);
        REQUIRE(seg.caps.size() == bed.domes.size());
        double pulled = 0;
        for (size_t i = 0; i < bed.domes.size(); ++i)
            pulled += seg.caps[i].y_mm - bed.domes[i].y_mm;
        CHECK(pulled / static_cast<double>(bed.domes.size()) == Approx(-1.0).margin(0.15));
        const std::vector<CapMeasurement> before = seg.caps;
        const ShadingShift shift = correct_shading(seg, m.height, no_fill, m.raster, SegmentConfig{});
        CHECK(shift.caps == static_cast<int>(bed.domes.size()));
        CHECK(shift.applied);
        CHECK(shift.y_mm == Approx(1.0).margin(0.2));
        for (size_t i = 0; i < bed.domes.size(); ++i) {
            INFO("cap " << i);
            CHECK(seg.caps[i].y_mm == Approx(bed.domes[i].y_mm).margin(0.3));
            CHECK(seg.caps[i].x_mm == before[i].x_mm); // across the rail, nothing moves
            CHECK(seg.caps[i].diameter_mm == before[i].diameter_mm);
        }
        CHECK(cv::countNonZero(seg.labels != pulled_toward_minus_y(m.truth, 1)) == 0);
    }
    SECTION("true outlines stay where they are") {
        Segmentation seg = segmentation_of(m.truth, m.height, m.raster);
        const ShadingShift shift = correct_shading(seg, m.height, no_fill, m.raster, SegmentConfig{});
        CHECK(shift.applied);
        CHECK(std::abs(shift.y_mm) < 0.15);
    }
    SECTION("a hole in the depth over half of each cap's +y edge leaves those columns out, not the pull") {
        cv::Mat holed = m.height.clone();
        for (const Dome& d : bed.domes)
            for (int y = static_cast<int>(d.y_mm + 0.5 * d.diameter_mm) - 5;
                 y <= static_cast<int>(d.y_mm + 0.5 * d.diameter_mm); ++y)
                for (int x = static_cast<int>(d.x_mm - 10); x <= static_cast<int>(d.x_mm); ++x)
                    holed.at<float>(y, x) = std::numeric_limits<float>::quiet_NaN();
        Segmentation seg = segmentation_of(pulled_toward_minus_y(m.truth, 1), m.height, m.raster);
        const ShadingShift shift = correct_shading(seg, holed, no_fill, m.raster, SegmentConfig{});
        CHECK(shift.caps == static_cast<int>(bed.domes.size()));
        CHECK(shift.applied);
        CHECK(shift.y_mm == Approx(1.0).margin(0.2));
    }
    SECTION("more than a light explains is reported and left") {
        Segmentation seg = segmentation_of(pulled_toward_minus_y(m.truth, 3), m.height, m.raster);
        const std::vector<CapMeasurement> before = seg.caps;
        const ShadingShift shift = correct_shading(seg, m.height, no_fill, m.raster, SegmentConfig{});
        CHECK_FALSE(shift.applied);
        CHECK(shift.y_mm == Approx(3.0).margin(0.3));
        REQUIRE(seg.warnings.size() == 1);
        CHECK(seg.warnings[0].find("not corrected") != std::string::npos);
        CHECK(seg.caps[0].y_mm == before[0].y_mm);
    }
    SECTION("off, nothing is measured or moved") {
        Segmentation seg = segmentation_of(pulled_toward_minus_y(m.truth, 1), m.height, m.raster);
        SegmentConfig off;
        off.shading_max_shift_mm = 0;
        const ShadingShift shift = correct_shading(seg, m.height, no_fill, m.raster, off);
        CHECK_FALSE(shift.applied);
        CHECK(shift.caps == 0);
    }
}

TEST_CASE("shading: an edge against a neighbour does not count, and too few free caps move nothing", "[segment]") {
    SyntheticBed bed = free_caps(3, 2); // six free caps, under the twelve it needs
    // Pairs touching along the rail: every column through either meets the
    // other at one end, where the neighbour's depth would join its own.
    bed.height_mm = 260;
    for (int i = 0; i < 4; ++i) {
        bed.domes.push_back({30.0 + 45.0 * i, 150.0, 26.0, 18.0, 8.0});
        bed.domes.push_back({30.0 + 45.0 * i, 150.0 + 23.0, 26.0, 18.0, 8.0});
    }
    bed.width_mm = 220;
    const auto m = render_bed(bed);
    Segmentation seg = segmentation_of(pulled_toward_minus_y(m.truth, 1), m.height, m.raster);
    const std::vector<CapMeasurement> before = seg.caps;
    const cv::Mat no_fill = cv::Mat::zeros(m.height.size(), CV_8U);
    const ShadingShift shift = correct_shading(seg, m.height, no_fill, m.raster, SegmentConfig{});
    CHECK(shift.caps == 6);
    CHECK_FALSE(shift.applied);
    for (size_t i = 0; i < seg.caps.size(); ++i)
        CHECK(seg.caps[i].y_mm == before[i].y_mm);
    SegmentConfig fewer;
    fewer.shading_min_caps = 6;
    CHECK(correct_shading(seg, m.height, no_fill, m.raster, fewer).y_mm == Approx(1.0).margin(0.2));
}
