// Each segmentation stage alone, on procedural mosaics whose truth is exact.
#include "synthetic_bed.h"

#include "capwatch/pipeline/segment.h"

#include <catch2/catch.hpp>
#include <opencv2/imgproc.hpp>

#include <cmath>
#include <set>

using namespace capwatch::pipeline;
using capwatch::testing::Dome;
using capwatch::testing::render_bed;
using capwatch::testing::SyntheticBed;

namespace {

// A min-max-free height image: a dome of `radius` px at `centre`.
cv::Mat1f dome_image(cv::Size size, cv::Point2d centre, double radius, double top, double edge) {
    cv::Mat1f h = cv::Mat1f::zeros(size);
    for (int y = 0; y < size.height; ++y)
        for (int x = 0; x < size.width; ++x) {
            const double q2 = (std::pow(x - centre.x, 2) + std::pow(y - centre.y, 2)) / (radius * radius);
            if (q2 <= 1.0)
                h(y, x) = static_cast<float>(edge + (top - edge) * std::sqrt(1.0 - q2));
        }
    return h;
}

} // namespace

TEST_CASE("preprocess fits the casing plane under the caps and homogenises unknown depth", "[segment]") {
    SyntheticBed bed;
    bed.casing_tilt_x = 0.02; // 4 mm across the bed
    bed.domes = {{60, 60, 40, 30, 12}, {140, 130, 30, 22, 9}};
    auto m = render_bed(bed);
    m.height.at<float>(100, 100) = std::nanf("");
    m.height(cv::Rect(10, 150, 20, 20)).setTo(std::nanf(""));
    const SegmentConfig config;
    const Preprocessed pre = preprocess(m.rgb, m.height, config);
    // The plane's slope is the tilt (per px at 1 mm/px), its offset ~0.
    CHECK(pre.casing_plane[1] == Approx(0.02).margin(0.002));
    CHECK(std::abs(pre.casing_plane[0]) < 0.6);
    CHECK(pre.casing_samples > 1000);
    // Unknown pixels are not valid and hold the casing's level, never NaN.
    CHECK(pre.valid(100, 100) == 0);
    CHECK(pre.height(160, 20) == 0.0f);
    CHECK(cv::checkRange(pre.height));
    // The dome's top stands its height above the tilted casing beneath it.
    CHECK(pre.height(60, 60) == Approx(30.0 - 0.02 * 60).margin(0.7));
    // Otsu puts the caps' bright tops in the foreground and the peat out of it.
    CHECK(pre.otsu(60, 60) == 255);
    CHECK(pre.otsu(190, 100) == 0);
    CHECK(pre.cap_gray > pre.casing_gray + 60);
}

TEST_CASE("preprocess's casing plane settles under a dense bed whose cap sides stand in the casing's band", "[segment]") {
    // Shaded cap sides, clumps and the casing a cap's stereo depth bleeds
    // over are dark, so background, and stand up to 20 mm high. On a dense
    // bed they are much of the background, and a fit that stopped after
    // three passes stayed above the casing (tuning seed 103, stereo depth:
    // 1.8 mm, and every cap read that much low).
    SyntheticBed bed;
    bed.width_mm = 300;
    bed.height_mm = 300;
    bed.casing_tilt_x = 0.01;
    bed.noise_mm = 0.3;
    for (int row = 0; row < 6; ++row)
        for (int col = 0; col < 6; ++col)
            bed.domes.push_back({30.0 + 48.0 * col, 30.0 + 48.0 * row, 34, 26, 9});
    auto m = render_bed(bed);
    cv::Mat1b cap_px = m.truth != 0;
    cv::Mat1b near_cap;
    cv::dilate(cap_px, near_cap, cv::getStructuringElement(cv::MORPH_ELLIPSE, {13, 13}));
    cv::Mat1f height = m.height;
    long raised = 0, casing = 0;
    for (int y = 0; y < height.rows; ++y)
        for (int x = 0; x < height.cols; ++x) {
            if (cap_px(y, x))
                continue;
            ++casing;
            if (near_cap(y, x)) {
                // 5-20 mm up: inside the first pass's band, outside the last's.
                height(y, x) += static_cast<float>(5.0 + 15.0 * ((x * 7 + y * 13) % 11) / 10.0);
                ++raised;
            }
        }
    INFO(raised << " of " << casing << " casing pixels raised");
    REQUIRE(raised > casing / 3);
    const Preprocessed pre = preprocess(m.rgb, height, SegmentConfig{});
    // Where the plane lies over the bed's middle and how it tilts.
    const double middle = pre.casing_plane[0] + pre.casing_plane[1] * 150 + pre.casing_plane[2] * 150;
    INFO("plane " << pre.casing_plane[0] << " + " << pre.casing_plane[1] << " x + " << pre.casing_plane[2] << " y");
    CHECK(std::abs(middle - 0.01 * 150) < 0.2);
    CHECK(pre.casing_plane[1] == Approx(0.01).margin(0.002));
    CHECK(std::abs(pre.casing_plane[2]) < 0.002);
}

TEST_CASE("depth peak markers: one per dome, and the proximity filter joins close peaks", "[segment][rd-guidenet]") {
    SyntheticBed bed;
    bed.domes = {{40, 40, 30, 25, 8}, {120, 50, 44, 32, 12}, {60, 140, 18, 14, 6}, {150, 150, 36, 28, 10}};
    const auto m = render_bed(bed);
    const SegmentConfig config;
    const Preprocessed pre = preprocess(m.rgb, m.height, config);
    const auto markers = depth_peak_markers(pre.height, pre.otsu, 1.0, config);
    REQUIRE(markers.size() == bed.domes.size());
    for (const Dome& d : bed.domes) {
        double nearest = 1e9;
        for (const cv::Point& p : markers)
            nearest = std::min(nearest, std::hypot(p.x + 0.5 - d.x_mm, p.y + 0.5 - d.y_mm));
        CHECK(nearest < 3.0);
    }
    // Two small caps 18 mm apart (4 mm of casing between) are one cap to
    // the paper's 19.5 mm filter ...
    const cv::Mat1f twin = cv::max(dome_image({100, 60}, {41, 30}, 7, 16, 6), dome_image({100, 60}, {59, 30}, 7, 15, 6));
    const cv::Mat1b fg = twin > 0;
    CHECK(depth_peak_markers(twin, fg, 1.0, config).size() == 1);
    // ... and two with a smaller separation.
    SegmentConfig close = config;
    close.min_marker_separation_mm = 5.0;
    CHECK(depth_peak_markers(twin, fg, 1.0, close).size() == 2);
}

TEST_CASE("ring gradient G(r) of Eq. 5 peaks at a step's radius", "[segment][rd-guidenet]") {
    // A flat-topped disc of radius 9 px in a 41x41 patch: the only descent
    // is from ring 9 to ring 10 (square rings, so the disc's axis points).
    cv::Mat1f patch = cv::Mat1f::zeros(41, 41);
    for (int y = 0; y < 41; ++y)
        for (int x = 0; x < 41; ++x)
            if (std::max(std::abs(x - 20), std::abs(y - 20)) <= 9)
                patch(y, x) = 1.0f;
    const auto g = ring_gradient_profile(patch);
    REQUIRE(g.size() == 20);
    const auto peak = std::max_element(g.begin(), g.end()) - g.begin();
    CHECK(peak == 9);
    CHECK(g[9] == Approx(1.0)); // every ring-9 pixel sees only 0s on ring 10
    CHECK(g[5] == 0.0);
    CHECK(g[12] == 0.0);
}

TEST_CASE("radial boundary finds a dome's edge and stops at a touching neighbour", "[segment][rd-guidenet]") {
    const cv::Mat1f lone = dome_image({101, 101}, {50, 50}, 18, 30, 10);
    const auto rays = radial_boundary(lone, {50, 50}, 35, 36);
    REQUIRE(rays.size() == 36);
    for (const RayBoundary& r : rays)
        CHECK(r.radius_px == Approx(18.5).margin(1.5));

    // A taller neighbour to the right, its dome touching at x = 68: the ray
    // toward it must not run up the neighbour's side.
    const cv::Mat1f pair = cv::max(lone, dome_image({101, 101}, {88, 50}, 20, 36, 12));
    const auto rays2 = radial_boundary(pair, {50, 50}, 35, 36);
    CHECK(rays2[0].radius_px < 21.0);   // angle 0: toward the neighbour
    CHECK(rays2[18].radius_px == Approx(18.5).margin(1.5)); // away from it
}

TEST_CASE("refinement passes replace or drop a stray boundary point", "[segment][rd-guidenet]") {
    std::vector<RayBoundary> rays(36);
    for (int k = 0; k < 36; ++k) {
        rays[static_cast<size_t>(k)].angle_rad = 2 * CV_PI * k / 36;
        rays[static_cast<size_t>(k)].radius_px = 20.0;
    }
    rays[5].radius_px = 34.0;  // strayed onto a neighbour, but its backup fits
    rays[5].backup_px = 20.5;
    rays[20].radius_px = 3.0;  // a noise peak near the marker, no backup
    const auto points = refine_boundary(rays, {100, 100}, 10.0, 10, 2.5);
    REQUIRE(points.size() == 35);
    for (const auto& p : points)
        CHECK(cv::norm(p - cv::Point2f(100, 100)) == Approx(20.0).margin(0.6));
}

TEST_CASE("overlap resolution gives each pixel one owner, split along the valley", "[segment][rd-guidenet]") {
    const cv::Size size(120, 80);
    const cv::Mat1f h = cv::max(dome_image(size, {40, 40}, 22, 30, 10), dome_image(size, {78, 40}, 22, 30, 10));
    // Hull masks that overlap by ~14 px around the valley at x = 59.
    std::vector<InstanceMask> masks;
    for (const cv::Point c : {cv::Point(40, 40), cv::Point(78, 40)}) {
        InstanceMask m{cv::Rect(c.x - 28, 12, 57, 57), cv::Mat1b::zeros(57, 57)};
        cv::circle(m.mask, {28, 28}, 27, 255, cv::FILLED);
        masks.push_back(m);
    }
    cv::Mat1f smoothed;
    cv::GaussianBlur(h, smoothed, {5, 5}, 0);
    const cv::Mat1i labels = resolve_overlaps(masks, size, smoothed, 5);
    double hi = 0;
    cv::minMaxLoc(labels, nullptr, &hi);
    REQUIRE(hi == 2);
    CHECK(labels(40, 45) == 1);
    CHECK(labels(40, 73) == 2);
    // The split sits at the valley (x 59 +- 2 along the centre line).
    int first_two = -1;
    for (int x = 30; x < 90 && first_two < 0; ++x)
        if (labels(40, x) == 2)
            first_two = x;
    CHECK(std::abs(first_two - 59.5) <= 2.5);
}

TEST_CASE("structure mask finds a bin rim but not a row of touching caps", "[segment]") {
    SyntheticBed bed;
    bed.width_mm = 300;
    bed.rims = {{0, 20, 300, 10}};
    for (int i = 0; i < 7; ++i) // a row of touching 40 mm caps, as tall as the rim
        bed.domes.push_back({30.0 + 38.0 * i, 120, 40, 40, 20});
    const auto m = render_bed(bed);
    const SegmentConfig config;
    const cv::Mat1b s = structure_mask(m.height, 1.0, config);
    CHECK(s(25, 150) == 255);
    CHECK(s(25, 5) == 255);
    for (int i = 0; i < 7; ++i)
        CHECK(s(120, static_cast<int>(30 + 38 * i)) == 0);
}

TEST_CASE("flood: touching caps part at their crease, depth noise does not split a cap", "[segment]") {
    const cv::Size size(140, 80);
    const cv::Mat1f pair = cv::max(dome_image(size, {45, 40}, 24, 32, 12), dome_image(size, {90, 40}, 22, 26, 10));
    const cv::Mat1b fg = pair > 3.0f;
    int markers = 0;
    const cv::Mat1i two = flood_instances(pair, fg, SegmentConfig{}, &markers);
    CHECK(markers == 2);
    CHECK(two(40, 45) != two(40, 90));
    CHECK(two(40, 45) > 0);

    // One dome with bumps of 1 mm: still one basin.
    cv::Mat1f bumpy = dome_image(size, {70, 40}, 30, 30, 10);
    for (int y = 0; y < size.height; ++y)
        for (int x = 0; x < size.width; ++x)
            if (bumpy(y, x) > 0)
                bumpy(y, x) += static_cast<float>(0.5 * std::sin(x * 0.7) * std::cos(y * 0.9));
    const cv::Mat1i one = flood_instances(bumpy, bumpy > 3.0f, SegmentConfig{}, &markers);
    CHECK(markers == 1);
}

TEST_CASE("flood: a cap stereo left in three flat-topped pieces is one cap, and three caps in a row stay three",
          "[segment]") {
    // The flood surface of a big cap whose top stereo read as a crater: a
    // middle and two pieces of its ring, each peak 4 mm over its saddle
    // with the middle, the two ring pieces apart. Either pair misses the
    // third's bite out of the disc (solidity ~0.91); all three are the disc.
    const cv::Size size(140, 80);
    const cv::Point2d centre(70, 40);
    const double pi = std::acos(-1.0);
    const auto ring_at = [&](double deg) {
        return centre + 16.0 * cv::Point2d(std::cos(deg * pi / 180), std::sin(deg * pi / 180));
    };
    const cv::Point2d a = ring_at(150), b = ring_at(230);
    cv::Mat1f pieces = cv::Mat1f::zeros(size);
    for (int y = 0; y < size.height; ++y)
        for (int x = 0; x < size.width; ++x) {
            const cv::Point2d p(x, y);
            if (cv::norm(p - centre) <= 26)
                pieces(y, x) = static_cast<float>(std::max({40 - 0.6 * cv::norm(p - centre), 37 - cv::norm(p - a),
                                                            37 - cv::norm(p - b)}));
        }
    int markers = 0;
    const cv::Mat1i one = flood_instances(pieces, pieces > 0.0f, SegmentConfig{}, &markers);
    CHECK(markers == 1);
    CHECK(one(cvRound(a.y), cvRound(a.x)) == one(40, 70));
    CHECK(one(cvRound(b.y), cvRound(b.x)) == one(40, 70));

    // Three caps in a row, each 5 mm over its saddles: no pair and not
    // the three make a disc.
    cv::Mat1f row = cv::Mat1f::zeros(size);
    for (int y = 0; y < size.height; ++y)
        for (int x = 0; x < size.width; ++x)
            for (const double cx : {40.0, 70.0, 100.0})
                if (const double d = std::hypot(x - cx, y - 40.0); d <= 16)
                    row(y, x) = std::max(row(y, x), static_cast<float>(37 - 0.35 * d));
    const cv::Mat1i three = flood_instances(row, row > 0.0f, SegmentConfig{}, &markers);
    CHECK(markers == 3);
    CHECK(std::set<int>{three(40, 40), three(40, 70), three(40, 100)}.size() == 3);
}

TEST_CASE("measurements are true sizes at any raster resolution", "[segment]") {
    // The same 30 mm cap drawn at 0.5, 1 and 2 mm/px gives the same mm.
    for (const double mm_per_px : {0.5, 1.0, 2.0}) {
        SyntheticBed bed;
        bed.width_mm = bed.height_mm = 100;
        bed.mm_per_px = mm_per_px;
        bed.domes = {{50, 50, 30, 24, 9}};
        const auto m = render_bed(bed);
        const cv::Mat labels = m.truth.clone();
        const auto caps = measure_caps(labels, m.height, m.raster);
        REQUIRE(caps.size() == 1);
        const CapMeasurement& c = caps[0];
        INFO("mm_per_px " << mm_per_px);
        CHECK(c.x_mm == Approx(50).margin(0.3));
        CHECK(c.y_mm == Approx(50).margin(0.3));
        CHECK(c.diameter_mm == Approx(30).margin(0.25 + 0.5 * mm_per_px));
        CHECK(c.area_mm2 == Approx(CV_PI * 15 * 15).epsilon(0.04 * mm_per_px));
        CHECK(c.feret_mm == Approx(30).margin(1.0 * mm_per_px + 0.3));
        CHECK(c.height_mm == Approx(24).margin(0.4));
        CHECK(c.circularity > 0.85);
        CHECK(c.flatness == Approx(24.0 / 30.0).margin(0.03));
        CHECK(c.hidden_share == 0.0);
        // The compact outline of a disc: every sector at its radius.
        REQUIRE(c.outline_radius_mm.size() == static_cast<size_t>(kOutlineSectors));
        for (const float r : c.outline_radius_mm)
            CHECK(r == Approx(15).margin(0.2 + 0.75 * mm_per_px));
    }
}

TEST_CASE("cap tops: measured on the smoothed heights, noise does not lift them", "[segment]") {
    SyntheticBed bed;
    bed.width_mm = bed.height_mm = 160;
    bed.noise_mm = 2.0; // per pixel: the raw top percentile takes its upper tail
    bed.domes = {{40, 40, 36, 28, 10}, {110, 45, 22, 16, 6}, {45, 115, 48, 24, 15}, {115, 115, 30, 31, 9}};
    const auto m = render_bed(bed);
    Segmentation seg;
    seg.labels = m.truth.clone();
    seg.height = m.height;
    seg.caps = measure_caps(seg.labels, seg.height, m.raster);
    REQUIRE(seg.caps.size() == bed.domes.size());
    const std::vector<CapMeasurement> raw = seg.caps;
    cv::Mat filled = cv::Mat::zeros(m.height.size(), CV_8U);
    CHECK(measure_cap_tops(seg, filled, m.raster, SegmentConfig{}) == static_cast<int>(bed.domes.size()));
    double raw_bias = 0;
    for (size_t i = 0; i < bed.domes.size(); ++i) {
        INFO("dome " << i << ": top " << bed.domes[i].top_mm << ", raw " << raw[i].height_mm << ", smoothed "
                     << seg.caps[i].height_mm);
        CHECK(seg.caps[i].height_mm == Approx(bed.domes[i].top_mm).margin(0.5));
        CHECK(seg.caps[i].flatness == Approx(seg.caps[i].height_mm / seg.caps[i].diameter_mm));
        raw_bias += raw[i].height_mm - bed.domes[i].top_mm;
    }
    // The raw 97th percentile takes the noise's upper tail.
    CHECK(raw_bias / static_cast<double>(bed.domes.size()) > 1.0);
    // Filled heights do not count: a cap whose top was all filled keeps
    // its height from the rest.
    Segmentation off = seg;
    SegmentConfig none;
    none.cap_top_smooth_mm = 0;
    CHECK(measure_cap_tops(off, filled, m.raster, none) == 0);
    CHECK(off.caps[0].height_mm == seg.caps[0].height_mm);
}

TEST_CASE("a partly hidden cap is measured whole from its free outline", "[segment]") {
    SyntheticBed bed;
    bed.domes = {{80, 100, 50, 40, 18}, {110, 100, 40, 26, 10}}; // the second is partly hidden
    const auto m = render_bed(bed);
    const auto caps = measure_caps(m.truth, m.height, m.raster);
    REQUIRE(caps.size() == 2);
    const CapMeasurement& hidden = caps[1];
    CHECK(hidden.hidden_share > 0.1);
    CHECK(hidden.visible_diameter_mm < 36.0);           // what shows is smaller ...
    CHECK(hidden.diameter_mm == Approx(40).margin(1.5)); // ... the cap is not
    CHECK(std::hypot(hidden.x_mm - 110, hidden.y_mm - 100) < 1.5);
    // Its outline reaches the whole radius on the free side (+x, sectors
    // around 0 degrees) and falls short where the neighbour covers it.
    REQUIRE(hidden.outline_radius_mm.size() == static_cast<size_t>(kOutlineSectors));
    const auto& r = hidden.outline_radius_mm;
    CHECK(r[0] == Approx(20).margin(1.5));
    CHECK(r[kOutlineSectors - 1] == Approx(20).margin(1.5));
    CHECK(r[kOutlineSectors / 2] < 15.0);
    CHECK(r[kOutlineSectors / 2 - 1] < 15.0);
}

TEST_CASE("segment finds every cap of a synthetic bed, none on the rim, by both methods", "[segment]") {
    SyntheticBed bed;
    bed.width_mm = 260;
    bed.height_mm = 220;
    bed.noise_mm = 0.3;
    bed.rims = {{0, 0, 260, 10}, {0, 0, 10, 220}};
    bed.domes = {{50, 50, 40, 32, 12},  {88, 52, 36, 26, 10}, {160, 60, 50, 36, 16}, {60, 150, 22, 17, 7},
                 {120, 160, 30, 24, 9}, {200, 170, 44, 30, 14}, {232, 120, 26, 20, 8}, {20, 110, 18, 14, 6}};
    const auto m = render_bed(bed);
    for (const SegmentMethod method : {SegmentMethod::Watershed, SegmentMethod::RdGuideNet}) {
        SegmentConfig config;
        config.method = method;
        const Segmentation s = segment(m.rgb, m.height, m.raster, config);
        INFO(to_string(method));
        const double min_iou = method == SegmentMethod::Watershed ? 0.85 : 0.6;
        std::set<int> used;
        for (size_t i = 0; i < bed.domes.size(); ++i) {
            const int l = capwatch::testing::label_on(s.labels, m.truth, static_cast<int>(i) + 1);
            INFO("dome " << i);
            REQUIRE(l > 0);
            CHECK(capwatch::testing::iou_of(s.labels, l, m.truth, static_cast<int>(i) + 1) > min_iou);
            used.insert(l);
        }
        if (method == SegmentMethod::Watershed) {
            CHECK(s.caps.size() == bed.domes.size()); // nothing on the rims
            for (size_t i = 0; i < s.caps.size(); ++i)
                CHECK(s.caps[i].label == static_cast<int>(i) + 1);
        }
        CHECK(used.size() == bed.domes.size());
    }
}

namespace {

// A segmentation of `height` whose instances are exactly `labels`.
Segmentation segmentation_of(const cv::Mat1i& labels, const cv::Mat1f& height, const Raster& raster) {
    Segmentation s;
    s.labels = labels.clone();
    s.height = height;
    s.flood_height = height;
    s.caps = measure_caps(s.labels, height, raster);
    return s;
}

// Every cap's measurements are those of a fresh measure_caps() of the final
// labels: a stage that measures only what it changed must agree.
void require_measured_as_final(const Segmentation& s, const Raster& raster) {
    const std::vector<CapMeasurement> fresh = measure_caps(s.labels, s.height, raster);
    REQUIRE(fresh.size() == s.caps.size());
    for (size_t i = 0; i < fresh.size(); ++i) {
        INFO("label " << i + 1);
        CHECK(s.caps[i].label == fresh[i].label);
        CHECK(s.caps[i].area_px == fresh[i].area_px);
        CHECK(s.caps[i].hidden_share == fresh[i].hidden_share);
        CHECK(s.caps[i].diameter_mm == fresh[i].diameter_mm);
        CHECK(s.caps[i].x_mm == fresh[i].x_mm);
        CHECK(s.caps[i].outline_radius_mm == fresh[i].outline_radius_mm);
    }
}

// A 36 mm cap and a 12 mm pin touching its side, lower than its flank.
SyntheticBed pin_beside_cap() {
    SyntheticBed bed;
    bed.width_mm = 120;
    bed.height_mm = 100;
    bed.domes = {{50, 50, 36, 26, 10}, {75, 50, 12, 9, 4}};
    return bed;
}

// Cap 1 of `truth` as label 1, its pixels inside `part` as label 2: how a
// previous scan that cut it would have labelled it.
cv::Mat1i cut_cap(const cv::Mat1i& truth, const cv::Rect& part) {
    cv::Mat1i cut = cv::Mat1i(truth == 1) / 255;
    cv::Mat1i inside = cut(part & cv::Rect(0, 0, cut.cols, cut.rows));
    inside.setTo(2, inside == 1);
    return cut;
}

} // namespace

TEST_CASE("temporal split: a pin merged into its neighbour is taken apart where the last scan saw two caps", "[segment][track]") {
    const auto m = render_bed(pin_beside_cap());
    const cv::Mat1i truth = m.truth;
    const cv::Mat1f height = m.height;
    const cv::Mat1i merged = cv::Mat1i(truth > 0) / 255, one = cv::Mat1i(truth == 1) / 255;
    const std::vector<char> both = {0, 1, 1}, pin_new = {0, 1, 0};
    SegmentConfig config;
    // A previous scan that cut the big cap in two through its top.
    const cv::Mat1i halves = cut_cap(truth, cv::Rect(50, 0, truth.cols, truth.rows));
    const auto splits_of_halves = [&](const std::vector<char>& established, const SegmentConfig& c) {
        Segmentation s = segmentation_of(one, height, m.raster);
        const int splits = split_by_previous(s, halves, established, m.raster, c);
        CHECK(s.caps.size() == 1 + static_cast<size_t>(splits));
        return splits;
    };

    SECTION("both caps established: split into the two, each close to its truth") {
        Segmentation s = segmentation_of(merged, height, m.raster);
        REQUIRE(s.caps.size() == 1);
        CHECK(split_by_previous(s, truth, both, m.raster, config) == 1);
        REQUIRE(s.caps.size() == 2);
        CHECK(s.split_by_previous == 1);
        for (int id = 1; id <= 2; ++id) {
            const int l = capwatch::testing::label_on(s.labels, truth, id);
            REQUIRE(l > 0);
            CHECK(capwatch::testing::iou_of(s.labels, l, truth, id) > 0.85);
            CHECK(s.caps[static_cast<size_t>(l - 1)].label == l);
        }
        const CapMeasurement& pin = s.caps[static_cast<size_t>(capwatch::testing::label_on(s.labels, truth, 2) - 1)];
        CHECK(pin.diameter_mm == Approx(12.0).margin(2.0));
        require_measured_as_final(s, m.raster);
    }
    SECTION("no previous scan, or one instance per previous cap: nothing changes") {
        Segmentation s = segmentation_of(merged, height, m.raster);
        CHECK(split_by_previous(s, cv::Mat(), both, m.raster, config) == 0);
        Segmentation apart = segmentation_of(truth, height, m.raster);
        CHECK(split_by_previous(apart, truth, both, m.raster, config) == 0);
        CHECK(apart.caps.size() == 2);
    }
    SECTION("a one-scan piece must show a dome of its own: halves of one cap stay one cap") {
        CHECK(splits_of_halves(pin_new, config) == 0);
        // It is the missing dome that decides: asked for none, and with
        // the one-disc test off, it splits.
        SegmentConfig lax = config;
        lax.split_min_dynamic_mm = 0.0;
        lax.merge_solidity = 1.01;
        CHECK(splits_of_halves(pin_new, lax) == 1);
    }
    SECTION("halves that together are one disc stay one cap, even established: an over-split does not live on") {
        CHECK(splits_of_halves(both, config) == 0);
        // It is the disc that decides: two half discs are cap-shaped, so
        // with that test off they split.
        SegmentConfig lax = config;
        lax.merge_solidity = 1.01;
        CHECK(splits_of_halves(both, lax) == 1);
    }
    SECTION("two instances whose line runs through a previous cap are drawn again where the last scan saw them") {
        // The flood's line wandered into the big cap (on stereo's flat
        // patches it can): one instance holds most of its left side, the
        // other the rest with the pin. Neither holds most of two caps.
        cv::Mat1i wandered = merged.clone();
        wandered(cv::Rect(52, 0, truth.cols - 52, truth.rows)).setTo(2, merged(cv::Rect(52, 0, truth.cols - 52, truth.rows)) == 1);
        Segmentation s = segmentation_of(wandered, height, m.raster);
        REQUIRE(s.caps.size() == 2);
        CHECK(split_by_previous(s, truth, both, m.raster, config) == 1);
        REQUIRE(s.caps.size() == 2);
        for (int id = 1; id <= 2; ++id) {
            const int l = capwatch::testing::label_on(s.labels, truth, id);
            REQUIRE(l > 0);
            CHECK(capwatch::testing::iou_of(s.labels, l, truth, id) > 0.85);
        }
        require_measured_as_final(s, m.raster);
    }
    SECTION("a sliver is not a cap: the instance stays whole") {
        // A strip 4 mm wide and 28 mm long across the cap: big enough to
        // count, too long for its width.
        const cv::Mat1i sliver = cut_cap(truth, cv::Rect(56, 36, 4, 28));
        Segmentation s = segmentation_of(one, height, m.raster);
        CHECK(split_by_previous(s, sliver, both, m.raster, config) == 0);
        CHECK(s.caps.size() == 1);
        // It is the shape that decides: allowed any elongation (and with
        // the one-disc test off, as the sliver and the rest are the disc), it splits.
        SegmentConfig lax = config;
        lax.max_elongation = 10.0;
        lax.merge_solidity = 1.01;
        Segmentation again = segmentation_of(one, height, m.raster);
        CHECK(split_by_previous(again, sliver, both, m.raster, lax) == 1);
    }
}

TEST_CASE("re-claim: a cap the last scan saw, standing where it stood and in no instance, is found again", "[segment][track]") {
    // The pin on the big cap's flank: the flood finds no peak of the pin's
    // own, and the big cap's instance leaves it out.
    const SyntheticBed bed = pin_beside_cap();
    const auto m = render_bed(bed);
    const cv::Mat1i truth = m.truth;
    const cv::Mat1f height = m.height;
    const cv::Mat1i merged = cv::Mat1i(truth > 0) / 255, big_only = cv::Mat1i(truth == 1) / 255;
    const cv::Mat1b caps_fg = truth > 0;
    SegmentConfig config;
    const auto with_foreground = [&](const cv::Mat1i& labels, const cv::Mat1b& fg) {
        Segmentation s = segmentation_of(labels, height, m.raster);
        s.foreground = fg;
        return s;
    };

    SECTION("the pin comes back as its own instance, the big cap untouched") {
        Segmentation s = with_foreground(big_only, caps_fg);
        REQUIRE(s.caps.size() == 1);
        CHECK(reclaim_previous(s, truth, m.raster, config) == 1);
        CHECK(s.reclaimed == 1);
        REQUIRE(s.caps.size() == 2);
        for (size_t i = 0; i < s.caps.size(); ++i)
            CHECK(s.caps[i].label == static_cast<int>(i) + 1);
        const int pin = capwatch::testing::label_on(s.labels, truth, 2);
        REQUIRE(pin == 2);
        CHECK(capwatch::testing::iou_of(s.labels, pin, truth, 2) > 0.85);
        CHECK(s.caps[1].diameter_mm == Approx(12.0).margin(2.0));
        CHECK(cv::countNonZero(cv::Mat1i(s.labels) == 1) == cv::countNonZero(big_only));
        require_measured_as_final(s, m.raster);
    }
    // The pin pressed against the big cap's side (their pixels touch).
    SyntheticBed pressed = bed;
    pressed.domes[1].x_mm = 73;
    const auto p = render_bed(pressed);
    const cv::Mat1i p_truth = p.truth;

    SECTION("it grows back to its size, and not up its neighbour's flank") {
        // The last scan saw the pin smaller, and nothing is labelled now.
        cv::Mat1b small_pin;
        cv::erode(cv::Mat1b(p_truth == 2), small_pin, cv::getStructuringElement(cv::MORPH_ELLIPSE, {3, 3}));
        const cv::Mat1i previous = cv::Mat1i(small_pin) / 255;
        Segmentation s = segmentation_of(cv::Mat1i::zeros(p_truth.size()), p.height, p.raster);
        s.foreground = p_truth > 0;
        CHECK(reclaim_previous(s, previous, p.raster, config) == 1);
        REQUIRE(s.caps.size() == 1);
        const cv::Mat1b found = cv::Mat1i(s.labels) == 1;
        CHECK(cv::countNonZero(found) > cv::countNonZero(small_pin));
        CHECK(cv::countNonZero(found & cv::Mat1b(p_truth == 1)) == 0);
        CHECK(capwatch::testing::iou_of(s.labels, 1, p_truth, 2) > 0.85);
        require_measured_as_final(s, p.raster);
    }
    SECTION("the cap it is pressed against is measured again: its outline meets the pin now") {
        Segmentation s = segmentation_of(cv::Mat1i(p_truth == 1) / 255, p.height, p.raster);
        s.foreground = p_truth > 0;
        REQUIRE(s.caps.size() == 1);
        CHECK(s.caps[0].hidden_share == 0.0);
        CHECK(reclaim_previous(s, p_truth, p.raster, config) == 1);
        REQUIRE(s.caps.size() == 2);
        CHECK(s.caps[0].hidden_share > 0.0);
        require_measured_as_final(s, p.raster);
    }
    SECTION("a picked pin leaves casing: nothing to re-claim") {
        SyntheticBed picked = bed;
        picked.domes.pop_back();
        const auto after = render_bed(picked);
        Segmentation s = segmentation_of(cv::Mat1i(after.truth), after.height, after.raster);
        s.foreground = cv::Mat1i(after.truth) > 0;
        CHECK(reclaim_previous(s, truth, after.raster, config) == 0);
        CHECK(s.caps.size() == 1);
        CHECK(s.reclaimed == 0);
    }
    SECTION("a pin that an instance holds is left to the split") {
        Segmentation s = with_foreground(merged, caps_fg);
        CHECK(reclaim_previous(s, truth, m.raster, config) == 0);
        CHECK(s.caps.size() == 1);
    }
    SECTION("pixels that are not cap foreground (casing colour, a rim) are not taken") {
        Segmentation s = with_foreground(big_only, cv::Mat1b(truth == 1));
        CHECK(reclaim_previous(s, truth, m.raster, config) == 0);
        CHECK(s.caps.size() == 1);
    }
    SECTION("no dome, no cap: a flat patch stays unclaimed") {
        cv::Mat1f flat = height.clone();
        flat.setTo(5.0f, truth == 2);
        Segmentation s = segmentation_of(big_only, flat, m.raster);
        s.foreground = caps_fg;
        CHECK(reclaim_previous(s, truth, m.raster, config) == 0);
        // It is the dome test that decides: asked for none, it is taken.
        SegmentConfig lax = config;
        lax.min_dome_mm = 0.0;
        Segmentation again = segmentation_of(big_only, flat, m.raster);
        again.foreground = caps_fg;
        CHECK(reclaim_previous(again, truth, m.raster, lax) == 1);
    }
    SECTION("no previous scan, or no foreground: nothing changes") {
        Segmentation s = with_foreground(big_only, caps_fg);
        CHECK(reclaim_previous(s, cv::Mat(), m.raster, config) == 0);
        Segmentation bare = segmentation_of(big_only, height, m.raster);
        CHECK(reclaim_previous(bare, truth, m.raster, config) == 0);
        CHECK(bare.caps.size() == 1);
    }
}

TEST_CASE("a cap beside a rejected instance is measured as the final labels show it", "[segment]") {
    // A short level strip (a stick, 40 mm by 4 mm: too short for a rim)
    // against a 30 mm cap: a basin of its own that is rejected (not a dome,
    // too long) and becomes casing, so the cap's outline is free there, not
    // hidden.
    SyntheticBed bed;
    bed.width_mm = 100;
    bed.height_mm = 100;
    bed.domes = {{50, 50, 30, 20, 8}};
    bed.rims = {cv::Rect2d(65, 30, 4, 40)};
    bed.rim_height_mm = 30.0;
    const auto m = render_bed(bed);
    const Segmentation s = segment(m.rgb, m.height, m.raster, SegmentConfig{});
    REQUIRE(s.caps.size() == 1);
    REQUIRE(s.rejected >= 1);
    CHECK(s.caps[0].hidden_share == 0.0);
    require_measured_as_final(s, m.raster);
}

TEST_CASE("far sides: a cap off the rail's axis moves outward by half the band its far side lost", "[segment]") {
    // Three 30 mm tall caps of 36 mm: left of the axis, on it, right of it.
    // A camera at x 0 with a second one 63 mm along +x, 749 mm up.
    Segmentation seg;
    seg.labels = cv::Mat1i::zeros(10, 10);
    for (const double x : {-250.0, 31.5, 250.0}) {
        CapMeasurement m;
        m.label = static_cast<int>(seg.caps.size()) + 1;
        m.area_px = 1000;
        m.x_mm = x;
        m.y_mm = 400.0;
        m.diameter_mm = 36.0;
        m.height_mm = 30.0;
        seg.caps.push_back(m);
    }
    ViewGeometry view;
    view.camera_height_mm = 749.0;
    view.stereo_baseline_mm = 63.0;
    for (int i = 0; i < 17; ++i)
        view.camera_mm.emplace_back(0.0, 60.0 * i);
    SegmentConfig config;
    config.far_side_loss_share = 0.1;

    SECTION("the correction follows the view's geometry") {
        Segmentation s = seg;
        CHECK(refit_far_sides(s, view, config) == 3);
        // Left cap: its -x side is seen across by the camera at +63 mm
        // (tangent (63 + 268) / 719), its +x side by neither.
        const double loss_left = 0.1 * 30.0 * (63.0 + 268.0) / 719.0;
        CHECK(s.caps[0].x_mm == Approx(-250.0 - 0.5 * loss_left).margin(1e-9));
        CHECK(s.caps[0].diameter_mm == Approx(36.0 + 2.0 / 3.14159265358979 * loss_left).margin(1e-9));
        // Right cap: its +x side is seen across by the camera at 0.
        const double loss_right = 0.1 * 30.0 * 268.0 / 719.0;
        CHECK(s.caps[2].x_mm == Approx(250.0 + 0.5 * loss_right).margin(1e-9));
        // Between the two cameras both sides lose alike: it stays put, and grows.
        CHECK(s.caps[1].x_mm == Approx(31.5).margin(1e-9));
        CHECK(s.caps[1].diameter_mm > 36.0);
        CHECK(s.caps[0].flatness == Approx(30.0 / s.caps[0].diameter_mm));
    }
    SECTION("one camera: the left cap loses less") {
        Segmentation s = seg;
        view.stereo_baseline_mm = 0.0;
        refit_far_sides(s, view, config);
        CHECK(s.caps[0].x_mm == Approx(-250.0 - 0.5 * 0.1 * 30.0 * 268.0 / 719.0).margin(1e-9));
    }
    SECTION("turned off, or with no view, nothing moves") {
        Segmentation s = seg;
        config.far_side_loss_share = 0.0;
        CHECK(refit_far_sides(s, view, config) == 0);
        config.far_side_loss_share = 0.1;
        CHECK(refit_far_sides(s, ViewGeometry{}, config) == 0);
        for (size_t i = 0; i < s.caps.size(); ++i) {
            CHECK(s.caps[i].x_mm == seg.caps[i].x_mm);
            CHECK(s.caps[i].diameter_mm == seg.caps[i].diameter_mm);
        }
    }
}
