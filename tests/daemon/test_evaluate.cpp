#include "capwatch/daemon/tools/evaluate.h"

#include <catch2/catch.hpp>
#include <opencv2/imgproc.hpp>

using namespace capwatch;
using app::score_scan;

namespace {

// Truth on a 1 mm raster: discs of `diameter` px at the given centres.
storage::GroundTruth truth_with(const std::vector<cv::Point3i>& discs /* x, y, diameter */) {
    storage::GroundTruth gt;
    gt.raster = {-100.0, -50.0, 1.0, 1.0};
    gt.labels = cv::Mat::zeros(100, 200, CV_16UC1);
    int id = 1;
    for (const auto& d : discs) {
        cv::circle(gt.labels, {d.x, d.y}, d.z / 2, cv::Scalar(id), cv::FILLED);
        storage::GtMushroom m;
        m.id = id++;
        m.x_mm = gt.raster.x0_mm + d.x + 0.5;
        m.y_mm = gt.raster.y0_mm + d.y + 0.5;
        m.cap_diameter_mm = d.z;
        m.cap_height_mm = 20.0;
        gt.mushrooms.push_back(m);
    }
    return gt;
}

// An export that predicts the truth exactly, on a raster of `mm_per_px`.
storage::ScanExport prediction_of(const storage::GroundTruth& gt, double mm_per_px, int id_offset = 100) {
    storage::ScanExport e;
    e.scan_id = "000001";
    e.raster = {gt.raster.x0_mm, gt.raster.y0_mm, mm_per_px, mm_per_px};
    const cv::Size size(static_cast<int>(200 / mm_per_px), static_cast<int>(100 / mm_per_px));
    e.labels = cv::Mat::zeros(size, CV_16UC1);
    for (const auto& m : gt.mushrooms) {
        const cv::Point c(static_cast<int>((m.x_mm - gt.raster.x0_mm) / mm_per_px),
                          static_cast<int>((m.y_mm - gt.raster.y0_mm) / mm_per_px));
        cv::circle(e.labels, c, static_cast<int>(m.cap_diameter_mm / 2 / mm_per_px), cv::Scalar(m.id + id_offset),
                   cv::FILLED);
        storage::ExportMushroom p;
        p.id = m.id + id_offset;
        p.x_mm = m.x_mm + 1.0;
        p.y_mm = m.y_mm;
        p.cap_diameter_mm = m.cap_diameter_mm - 2.0;
        p.cap_height_mm = m.cap_height_mm + 0.5;
        e.mushrooms.push_back(p);
    }
    return e;
}

} // namespace

TEST_CASE("eval: a perfect export scores 1, at any export resolution", "[eval]") {
    const auto gt = truth_with({{30, 30, 30}, {90, 50, 40}, {160, 60, 24}});
    for (const double mm_per_px : {1.0, 0.5, 2.0}) {
        INFO("export at " << mm_per_px << " mm/px");
        const auto s = score_scan(gt, prediction_of(gt, mm_per_px));
        CHECK(s.at50.tp == 3);
        CHECK(s.at50.fp == 0);
        CHECK(s.at50.fn == 0);
        CHECK(s.at70.f1() == 1.0);
        CHECK(s.pixels.f1() > (mm_per_px > 1.0 ? 0.9 : 0.97));
        REQUIRE(s.diameter_error_mm.size() == 3);
        CHECK(s.diameter_error_mm[0] == Approx(2.0));
        CHECK(s.height_error_mm[0] == Approx(-0.5));
        CHECK(s.centroid_error_mm[0] == Approx(1.0));
        CHECK(s.matches.size() == 3);
    }
}

TEST_CASE("eval: IoU thresholds, misses and false positives", "[eval]") {
    const auto gt = truth_with({{30, 30, 30}, {100, 50, 40}});
    auto pred = prediction_of(gt, 1.0);
    // Shift the second prediction by 9 px: IoU of two 40 px discs ~0.6,
    // a match at 0.5 but not at 0.7.
    pred.labels.setTo(0, pred.labels == 102);
    cv::circle(pred.labels, {109, 50}, 20, cv::Scalar(102), cv::FILLED);
    // And a false positive on bare casing.
    cv::circle(pred.labels, {170, 20}, 8, cv::Scalar(150), cv::FILLED);
    const auto s = score_scan(gt, pred);
    CHECK(s.at50.tp == 2);
    CHECK(s.at50.fp == 1);
    CHECK(s.at50.fn == 0);
    CHECK(s.at70.tp == 1);
    CHECK(s.at70.fp == 2);
    CHECK(s.at70.fn == 1);
    CHECK(s.false_positive_ids == std::vector<int>{150});

    // Nothing predicted: every cap is a miss.
    pred.labels.setTo(0);
    const auto none = score_scan(gt, pred);
    CHECK(none.at50.fn == 2);
    CHECK(none.at50.recall() == 0.0);
    CHECK(none.pixels.tp == 0);
}

TEST_CASE("eval: caps under 80 mm2 visible are neither misses nor false positives", "[eval]") {
    // A 9 px disc is ~64 mm2: under the floor.
    const auto gt = truth_with({{30, 30, 30}, {100, 50, 9}});
    auto pred = prediction_of(gt, 1.0);
    const auto found = score_scan(gt, pred);
    CHECK(found.ignored_caps == 1);
    CHECK(found.at50.tp == 1);
    CHECK(found.at50.fp == 0); // found on the small cap: not a false positive
    pred.labels.setTo(0, pred.labels == 102);
    const auto missed = score_scan(gt, pred);
    CHECK(missed.at50.fn == 0); // and not a miss either
    CHECK(missed.at50.tp == 1);
}

TEST_CASE("eval: centre errors by ninth of the bed show a mosaic squeezed in x as opposite signs", "[eval]") {
    // Nine caps, one in the middle of each ninth of the 200 x 100 mm truth.
    std::vector<cv::Point3i> discs;
    for (int row = 0; row < 3; ++row)
        for (int col = 0; col < 3; ++col)
            discs.push_back({33 + 67 * col, 17 + 33 * row, 16});
    const auto gt = truth_with(discs);
    auto pred = prediction_of(gt, 1.0);
    // A mosaic squeezed by 2 % about the middle of the bed: the left
    // column lands too far right and the right column too far left.
    const double mid_x = gt.raster.x0_mm + 100.0;
    for (auto& m : pred.mushrooms)
        for (const auto& g : gt.mushrooms)
            if (g.id + 100 == m.id)
                m.x_mm = mid_x + 0.98 * (g.x_mm - mid_x), m.y_mm = g.y_mm;
    const auto s = score_scan(gt, pred);
    REQUIRE(s.centre_errors.size() == 9);
    capwatch::app::EvalSummary summary;
    summary.add(s);
    const auto grid = summary.regions();
    for (int row = 0; row < 3; ++row) {
        INFO("row " << row);
        const auto& left = grid.cells[static_cast<size_t>(row * 3)];
        const auto& middle = grid.cells[static_cast<size_t>(row * 3 + 1)];
        const auto& right = grid.cells[static_cast<size_t>(row * 3 + 2)];
        CHECK(left.caps == 1);
        CHECK(left.mean_dx_mm == Approx(0.02 * 66.5).margin(0.01));
        CHECK(right.mean_dx_mm == Approx(-0.02 * 67.5).margin(0.01));
        CHECK(std::abs(middle.mean_dx_mm) < 0.05);
        CHECK(left.mean_dy_mm == Approx(0.0).margin(1e-9));
    }
    CHECK(grid.cells[0].x0_mm == Approx(-100.0));
    CHECK(grid.cells[8].y1_mm == Approx(50.0));
    CHECK(grid.worst_mae_mm() == Approx(0.02 * 67.5).margin(0.01));
}
