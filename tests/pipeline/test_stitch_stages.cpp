#include "capwatch/pipeline/stitch.h"

#include <catch2/catch.hpp>
#include <opencv2/imgproc.hpp>

#include <cmath>

using namespace capwatch::pipeline;

TEST_CASE("Frame positions: priors alone, and exact steps", "[pipeline][positions]") {
    const std::vector<double> reported{0, 60, 120, 180};
    const std::vector<double> steps{60.4, 59.8, 60.2};
    const std::vector<uint8_t> none{0, 0, 0}, all{1, 1, 1};
    const auto priors_only = solve_positions(reported, steps, none, 0.3, 0.1);
    for (size_t i = 0; i < reported.size(); ++i)
        CHECK(priors_only[i] == Approx(reported[i]));
    const auto solved = solve_positions(reported, steps, all, 0.3, 0.1);
    // Steps are trusted nine times more than positions: they come out nearly exact.
    for (size_t i = 0; i + 1 < solved.size(); ++i)
        CHECK(solved[i + 1] - solved[i] == Approx(steps[i]).margin(0.05));
    // ... and the chain stays anchored on the rail as a whole.
    double mean_shift = 0;
    for (size_t i = 0; i < solved.size(); ++i)
        mean_shift += (solved[i] - reported[i]) / solved.size();
    CHECK(std::abs(mean_shift) < 1e-9);
}

TEST_CASE("Frame positions: a step that fell back is left out", "[pipeline][positions]") {
    const std::vector<double> reported{0, 60, 120};
    const std::vector<double> steps{61.0, 1000.0};
    const std::vector<uint8_t> use{1, 0};
    const auto solved = solve_positions(reported, steps, use, 0.3, 0.1);
    CHECK(solved[1] - solved[0] == Approx(61.0).margin(0.1));
    CHECK(solved[2] == Approx(120.0).margin(0.01)); // only its prior speaks for it
}

TEST_CASE("Template match finds a sub-pixel shift", "[pipeline][match]") {
    cv::Mat1f base(80, 200);
    cv::RNG rng(7);
    rng.fill(base, cv::RNG::UNIFORM, 0, 255);
    cv::GaussianBlur(base, base, cv::Size(0, 0), 1.5);
    const cv::Mat1f templ = base(cv::Rect(20, 20, 120, 40)).clone();
    // Shift the search image by (2.3, -1.6) px.
    cv::Mat1f moved;
    const cv::Mat warp = (cv::Mat_<double>(2, 3) << 1, 0, 2.3, 0, 1, -1.6);
    cv::warpAffine(base, moved, warp, base.size(), cv::INTER_CUBIC, cv::BORDER_REFLECT);
    const MatchResult m = match_template(moved(cv::Rect(10, 10, 140, 60)), templ, 0.5);
    REQUIRE(m.ok);
    CHECK(m.shift_px.x == Approx(10 + 2.3).margin(0.15));
    CHECK(m.shift_px.y == Approx(10 - 1.6).margin(0.15));
    CHECK(m.score > 0.9);
}

TEST_CASE("Template match refuses a blank template, a low score and an edge peak", "[pipeline][match]") {
    const cv::Mat1f blank(20, 50, 100.0f);
    cv::Mat1f search(40, 80);
    cv::RNG rng(3);
    rng.fill(search, cv::RNG::UNIFORM, 0, 255);
    const MatchResult b = match_template(search, blank, 0.5);
    CHECK_FALSE(b.ok);
    CHECK(b.reason.find("no texture") != std::string::npos);
    cv::Mat1f other(20, 50);
    rng.fill(other, cv::RNG::UNIFORM, 0, 255);
    const MatchResult low = match_template(search, other, 0.9);
    CHECK_FALSE(low.ok);
    CHECK(low.reason.find("under") != std::string::npos);
    const MatchResult edge = match_template(search, search(cv::Rect(0, 0, 50, 20)).clone(), 0.5);
    CHECK_FALSE(edge.ok);
    CHECK(edge.reason.find("edge") != std::string::npos);
    CHECK_FALSE(match_template(blank, search, 0.5).ok); // search smaller than template
}

TEST_CASE("Fattened depth beside a cap is told from the cap's own edge", "[pipeline][fattening]") {
    // A bright cap (near, 7100) on dark casing (far, 7490); the matcher
    // spread the cap's depth two pixels onto the casing to its right.
    cv::Mat depth(20, 40, CV_16UC1, cv::Scalar(7490));
    cv::Mat1b gray(20, 40, uint8_t{60});
    depth(cv::Rect(0, 0, 20, 20)).setTo(7100);
    gray(cv::Rect(0, 0, 20, 20)).setTo(220);
    depth(cv::Rect(20, 0, 2, 20)).setTo(7100); // fattened: cap depth, casing colour
    CHECK(is_fattened_depth(depth, gray, 20, 10, 3, 100));
    CHECK(is_fattened_depth(depth, gray, 21, 10, 3, 100));
    CHECK_FALSE(is_fattened_depth(depth, gray, 19, 10, 3, 100)); // the cap's real edge
    CHECK_FALSE(is_fattened_depth(depth, gray, 10, 10, 3, 100)); // inside the cap
    CHECK_FALSE(is_fattened_depth(depth, gray, 30, 10, 3, 100)); // plain casing
}
