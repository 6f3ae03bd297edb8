// The stereo post-processing on synthetic disparity maps whose truth is
// known: the guided weighted median against a brute-force one, and the
// highlight repair on a cap with a specular crater, and on pits it must
// leave alone.
#include "capwatch/drivers/disparity_repair.h"

#include <catch2/catch.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

using namespace capwatch::drivers;

namespace {

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

// The definition, slowly: sort the window, take the first value whose
// cumulative weight reaches half the total.
float brute_median(const cv::Mat1f& d, const cv::Mat1b& g, int y, int x, int radius, int step, double sigma) {
    std::vector<std::pair<float, double>> s;
    for (int yy = y - radius; yy <= y + radius; ++yy)
        for (int xx = x - radius; xx <= x + radius; ++xx) {
            if (yy < 0 || xx < 0 || yy >= d.rows || xx >= d.cols || (yy - y) % step || (xx - x) % step)
                continue;
            if (std::isnan(d(yy, xx)))
                continue;
            const double di = double(g(yy, xx)) - double(g(y, x));
            s.push_back({d(yy, xx), std::exp(-0.5 * di * di / (sigma * sigma))});
        }
    std::sort(s.begin(), s.end());
    double total = 0;
    for (const auto& v : s)
        total += v.second;
    double acc = 0;
    for (const auto& v : s) {
        acc += v.second;
        if (acc >= 0.5 * total - 1e-6 * total)
            return v.first;
    }
    return s.back().first;
}

struct CapScene {
    cv::Mat1f dome;      // the true disparity
    cv::Mat1f measured;  // with the crater a highlight leaves
    cv::Mat1b gray;
    cv::Mat1b crater;    // where the crater is
};

// Casing at 58 px of disparity, textured dark; one cap of radius 30 px
// rising 2 px above it; a crater of 0.8 px and radius 8 px at its top. The
// highlight, when there is one, brightens the crater by up to 40 levels.
CapScene cap_with_crater(bool highlight) {
    CapScene s;
    const int n = 200;
    const double cx = 100, cy = 100, radius = 30, crater = 8;
    s.dome.create(n, n);
    s.gray.create(n, n);
    s.crater = cv::Mat1b(n, n, uchar(0));
    cv::RNG rng(5);
    for (int y = 0; y < n; ++y)
        for (int x = 0; x < n; ++x) {
            const double r2 = (x - cx) * (x - cx) + (y - cy) * (y - cy);
            const bool on_cap = r2 < radius * radius;
            s.dome(y, x) = static_cast<float>(58.0 + (on_cap ? 2.0 * (1.0 - r2 / (radius * radius)) : 0.0));
            s.gray(y, x) = cv::saturate_cast<uchar>(on_cap ? 180 - 20 * r2 / (radius * radius) : rng.uniform(30, 70));
        }
    s.measured = s.dome.clone();
    for (int y = 0; y < n; ++y)
        for (int x = 0; x < n; ++x) {
            const double r2 = (x - cx) * (x - cx) + (y - cy) * (y - cy);
            if (r2 >= crater * crater)
                continue;
            const double k = 1.0 - r2 / (crater * crater);
            s.measured(y, x) -= static_cast<float>(0.8 * k);
            s.crater(y, x) = 255;
            if (highlight)
                s.gray(y, x) = cv::saturate_cast<uchar>(s.gray(y, x) + 40 * k);
        }
    return s;
}

double max_abs_difference(const cv::Mat1f& a, const cv::Mat1f& b, const cv::Mat1b& where) {
    double worst = 0;
    for (int y = 0; y < a.rows; ++y)
        for (int x = 0; x < a.cols; ++x)
            if (where(y, x))
                worst = std::max(worst, std::abs(double(a(y, x)) - double(b(y, x))));
    return worst;
}

} // namespace

TEST_CASE("The guided weighted median is the brute-force one, NaN holes and ties included", "[camera][stereo]") {
    cv::RNG rng(17);
    cv::Mat1f d(37, 53);
    cv::Mat1b g(37, 53);
    for (int y = 0; y < d.rows; ++y)
        for (int x = 0; x < d.cols; ++x) {
            // Sixteenths, as SGBM gives them: many ties.
            d(y, x) = rng.uniform(0.0, 1.0) < 0.1 ? kNaN : static_cast<float>(rng.uniform(800, 900) / 16.0);
            g(y, x) = static_cast<uchar>(rng.uniform(0, 256));
        }
    struct Case {
        int radius, step;
        double sigma;
    };
    for (const Case c : {Case{1, 1, 5.0}, Case{3, 1, 5.0}, Case{6, 2, 5.0}, Case{4, 3, 40.0}}) {
        const cv::Mat1f out = guided_weighted_median(d, g, c.radius, c.step, c.sigma);
        long compared = 0, mismatched = 0;
        for (int y = 0; y < d.rows; ++y)
            for (int x = 0; x < d.cols; ++x) {
                if (std::isnan(d(y, x))) {
                    CHECK(std::isnan(out(y, x)));
                    continue;
                }
                ++compared;
                if (out(y, x) != brute_median(d, g, y, x, c.radius, c.step, c.sigma))
                    ++mismatched;
            }
        INFO("radius " << c.radius << " step " << c.step << " sigma " << c.sigma);
        CHECK(compared > 1500);
        CHECK(mismatched == 0);
    }
}

TEST_CASE("The guided weighted median keeps a cap's rim where a plain median moves it", "[camera][stereo]") {
    // A bright cap at 60 px on dark casing at 57 px, both noisy.
    cv::RNG rng(3);
    cv::Mat1f d(120, 120);
    cv::Mat1b g(120, 120);
    cv::Mat1b cap(120, 120, uchar(0));
    for (int y = 0; y < d.rows; ++y)
        for (int x = 0; x < d.cols; ++x) {
            const bool on_cap = std::hypot(x - 60.0, y - 60.0) < 25.0;
            cap(y, x) = on_cap ? 255 : 0;
            d(y, x) = static_cast<float>((on_cap ? 60.0 : 57.0) + rng.gaussian(0.2));
            g(y, x) = cv::saturate_cast<uchar>((on_cap ? 190.0 : 50.0) + rng.gaussian(3.0));
        }
    const auto moved = [&](const cv::Mat1f& out) {
        long n = 0;
        for (int y = 0; y < d.rows; ++y)
            for (int x = 0; x < d.cols; ++x)
                if (std::abs(out(y, x) - (cap(y, x) ? 60.0f : 57.0f)) > 1.0f)
                    ++n;
        return n;
    };
    const long guided = moved(guided_weighted_median(d, g, 6, 2, 5.0));
    const long plain = moved(guided_weighted_median(d, g, 6, 2, 1e6)); // every weight 1
    INFO("pixels moved across the rim: guided " << guided << ", plain " << plain);
    CHECK(guided == 0);
    CHECK(plain > 50);
}

TEST_CASE("A highlight's crater on a cap is refilled with the cap's dome", "[camera][stereo]") {
    CapScene s = cap_with_crater(true);
    REQUIRE(max_abs_difference(s.measured, s.dome, s.crater) > 0.7);
    cv::Mat1f repaired = s.measured.clone();
    const long raised = fill_specular_pits(repaired, s.gray);
    CHECK(raised > 100);
    // The crater's shallow edge is left as it is by design: less than
    // min_depth_px (0.15 px) below the closing, which fills flat and so a
    // little under the dome. The rest is the dome again.
    CHECK(max_abs_difference(repaired, s.dome, s.crater) < 0.2);
    REQUIRE(cv::mean(cv::abs(s.measured - s.dome), s.crater)[0] > 0.35);
    CHECK(cv::mean(cv::abs(repaired - s.dome), s.crater)[0] < 0.05);
    // Nothing outside the crater changes, and nothing is lowered.
    CHECK(max_abs_difference(repaired, s.measured, ~s.crater) == 0.0);
    for (int y = 0; y < repaired.rows; ++y)
        for (int x = 0; x < repaired.cols; ++x)
            REQUIRE(repaired(y, x) >= s.measured(y, x));
}

TEST_CASE("The highlight repair leaves a dull dent, the casing between caps and no-disparity holes alone", "[camera][stereo]") {
    SECTION("a dent with no highlight over it") {
        CapScene s = cap_with_crater(false);
        cv::Mat1f repaired = s.measured.clone();
        CHECK(fill_specular_pits(repaired, s.gray) == 0);
        CHECK(max_abs_difference(repaired, s.measured, cv::Mat1b(s.gray.size(), uchar(255))) == 0.0);
    }
    SECTION("the dark casing between two touching caps, and a hole") {
        const int n = 160;
        cv::Mat1f d(n, n);
        cv::Mat1b g(n, n);
        cv::RNG rng(9);
        for (int y = 0; y < n; ++y)
            for (int x = 0; x < n; ++x) {
                const double r1 = std::hypot(x - 50.0, y - 80.0), r2 = std::hypot(x - 110.0, y - 80.0);
                const double r = std::min(r1, r2);
                const bool on_cap = r < 28.0;
                d(y, x) = static_cast<float>(58.0 + (on_cap ? 2.0 * (1.0 - r * r / (28.0 * 28.0)) : 0.0));
                g(y, x) = cv::saturate_cast<uchar>(on_cap ? 185 : rng.uniform(30, 70));
            }
        d(80, 50) = kNaN;
        cv::Mat1f repaired = d.clone();
        CHECK(fill_specular_pits(repaired, g) == 0);
        CHECK(std::isnan(repaired(80, 50)));
    }
    SECTION("turned off") {
        CapScene s = cap_with_crater(true);
        SpecularPitOptions off;
        off.radius_px = 0;
        CHECK(fill_specular_pits(s.measured, s.gray, off) == 0);
    }
}
