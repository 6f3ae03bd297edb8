// Segmentation of bad or degenerate mosaics: no crash, no hang, a sensible
// result and a warning that says why.
#include "synthetic_bed.h"

#include "capwatch/pipeline/segment.h"

#include <catch2/catch.hpp>

#include <cmath>

using namespace capwatch::pipeline;
using capwatch::testing::render_bed;
using capwatch::testing::SyntheticBed;
using Catch::Matchers::Contains;

namespace {

std::string all_warnings(const Segmentation& s) {
    std::string text;
    for (const auto& w : s.warnings)
        text += w + "\n";
    return text;
}

const SegmentMethod kMethods[] = {SegmentMethod::Watershed, SegmentMethod::RdGuideNet};

SegmentConfig config_for(SegmentMethod method) {
    SegmentConfig c;
    c.method = method;
    return c;
}

} // namespace

TEST_CASE("a mosaic with no depth at all gives no caps and says why", "[segment][bad-input]") {
    SyntheticBed bed;
    bed.domes = {{60, 60, 40, 30, 12}};
    auto m = render_bed(bed);
    m.height.setTo(std::nanf(""));
    for (const SegmentMethod method : kMethods) {
        const Segmentation s = segment(m.rgb, m.height, m.raster, config_for(method));
        INFO(to_string(method));
        CHECK(s.caps.empty());
        CHECK(cv::countNonZero(s.labels) == 0);
        CHECK_THAT(all_warnings(s), Contains("no depth"));
    }
}

TEST_CASE("an all-compost bed gives no caps", "[segment][bad-input]") {
    SyntheticBed bed; // casing with relief and lime specks, nothing growing
    bed.noise_mm = 0.4;
    const auto m = render_bed(bed);
    for (const SegmentMethod method : kMethods) {
        const Segmentation s = segment(m.rgb, m.height, m.raster, config_for(method));
        INFO(to_string(method));
        CHECK(s.caps.empty());
    }
}

TEST_CASE("a bed where every cap touches its neighbours is split cap by cap", "[segment][bad-input]") {
    SyntheticBed bed;
    bed.width_mm = 240;
    bed.height_mm = 220;
    bed.noise_mm = 0.3;
    // A hexagonal pack of 34 mm caps 31 mm apart: each overlaps six others.
    int count = 0;
    for (int row = 0; row < 7; ++row)
        for (int col = 0; col < 7; ++col) {
            const double x = 25 + 31.0 * col + (row % 2 ? 15.5 : 0.0), y = 25 + 27.0 * row;
            bed.domes.push_back({x, y, 34, 26.0 + (count++ % 3), 10});
        }
    const auto m = render_bed(bed);
    const Segmentation s = segment(m.rgb, m.height, m.raster, config_for(SegmentMethod::Watershed));
    // Every cap its own instance, to within the ones cut by the border.
    CHECK(s.caps.size() >= bed.domes.size() - 2);
    CHECK(s.caps.size() <= bed.domes.size());
    int well_found = 0;
    for (size_t i = 0; i < bed.domes.size(); ++i) {
        const int l = capwatch::testing::label_on(s.labels, m.truth, static_cast<int>(i) + 1);
        well_found += l > 0 && capwatch::testing::iou_of(s.labels, l, m.truth, static_cast<int>(i) + 1) > 0.8;
    }
    CHECK(well_found >= static_cast<int>(bed.domes.size()) - 2);
    // The paper's method runs to the end on it too (it merges some).
    const Segmentation paper = segment(m.rgb, m.height, m.raster, config_for(SegmentMethod::RdGuideNet));
    CHECK(paper.caps.size() > bed.domes.size() / 2);
}

TEST_CASE("a 1x1 px mosaic, an empty one, and NaN or zero depth everywhere", "[segment][bad-input]") {
    const Raster raster{0, 0, 1.0, 1.0, 1, 1};
    for (const SegmentMethod method : kMethods) {
        INFO(to_string(method));
        const Segmentation one = segment(cv::Mat(1, 1, CV_8UC3, cv::Scalar(200, 200, 200)),
                                         cv::Mat(1, 1, CV_32FC1, cv::Scalar(30.0)), raster, config_for(method));
        CHECK(one.caps.empty());
        CHECK(one.labels.size() == cv::Size(1, 1));
        CHECK_THAT(all_warnings(one), Contains("smaller than the smallest cap"));

        const Segmentation none = segment(cv::Mat(0, 0, CV_8UC3), cv::Mat(0, 0, CV_32FC1), raster, config_for(method));
        CHECK(none.caps.empty());
        CHECK_FALSE(none.warnings.empty());

        // NaN (unknown) and a constant height with a constant image.
        const cv::Mat grey(120, 160, CV_8UC3, cv::Scalar(90, 90, 90));
        const Raster r2{0, 0, 1.0, 1.0, 160, 120};
        const Segmentation nan_depth =
            segment(grey, cv::Mat(120, 160, CV_32FC1, cv::Scalar(std::nan(""))), r2, config_for(method));
        CHECK(nan_depth.caps.empty());
        CHECK_THAT(all_warnings(nan_depth), Contains("no depth"));
        const Segmentation flat = segment(grey, cv::Mat(120, 160, CV_32FC1, cv::Scalar(0.0)), r2, config_for(method));
        CHECK(flat.caps.empty());
        CHECK_THAT(all_warnings(flat), Contains("no contrast"));
    }
}

TEST_CASE("mismatched or mistyped mosaic images are a contract violation", "[segment][bad-input]") {
    const Raster raster{0, 0, 1.0, 1.0, 10, 10};
    CHECK_THROWS_AS(segment(cv::Mat(10, 10, CV_8UC3), cv::Mat(10, 12, CV_32FC1), raster, SegmentConfig{}),
                    std::invalid_argument);
    CHECK_THROWS_AS(segment(cv::Mat(10, 10, CV_8UC1), cv::Mat(10, 10, CV_32FC1), raster, SegmentConfig{}),
                    std::invalid_argument);
    CHECK_THROWS_AS(segment(cv::Mat(10, 10, CV_8UC3), cv::Mat(10, 10, CV_16UC1), raster, SegmentConfig{}),
                    std::invalid_argument);
}
