#include "capwatch/daemon/stitch_check.h"

#include "capwatch/sim/ground_truth.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>

namespace capwatch::app {
namespace {
double share_within(const std::vector<double>& v, double limit) {
    if (v.empty())
        return 0.0;
    return double(std::count_if(v.begin(), v.end(), [&](double e) { return e <= limit; })) / double(v.size());
}
} // namespace

double StitchAccuracy::share_pairs_within(double px) const { return share_within(pair_error_px, px); }
double StitchAccuracy::share_caps_within(double mm) const { return share_within(cap_centre_error_mm, mm); }

void StitchAccuracy::add(const StitchAccuracy& o) {
    pair_error_px.insert(pair_error_px.end(), o.pair_error_px.begin(), o.pair_error_px.end());
    cap_centre_error_mm.insert(cap_centre_error_mm.end(), o.cap_centre_error_mm.begin(), o.cap_centre_error_mm.end());
    cap_pixels += o.cap_pixels;
    cap_pixels_ok += o.cap_pixels_ok;
    casing_pixels += o.casing_pixels;
    casing_pixels_ok += o.casing_pixels_ok;
    cap_pixels_unknown += o.cap_pixels_unknown;
    casing_pixels_unknown += o.casing_pixels_unknown;
    casing_clear_pixels += o.casing_clear_pixels;
    casing_clear_pixels_ok += o.casing_clear_pixels_ok;
}

StitchAccuracy check_stitch(const sim::BedModel& model, const SimulatedScan& scan, const pipeline::Mosaic& mosaic,
                            const pipeline::PinholeCamera& camera) {
    StitchAccuracy acc;
    for (size_t i = 0; i + 1 < scan.frames.size() && i < mosaic.pairs.size(); ++i) {
        const cv::Point2d d = scan.frames[i + 1].true_position_mm - scan.frames[i].true_position_mm;
        const cv::Point2d truth(d.x * camera.fx / camera.height_mm, d.y * camera.fy / camera.height_mm);
        acc.pair_error_px.push_back(cv::norm(mosaic.pairs[i].offset_px - truth));
    }

    const pipeline::Raster& R = mosaic.raster;
    sim::TopRaster tr;
    tr.x0_mm = R.x0_mm;
    tr.y0_mm = R.y0_mm;
    tr.mm_per_px = R.mm_per_px_x;
    tr.width = R.width;
    tr.height = R.height;
    const sim::TopView truth = sim::render_top_view(model, scan.state, tr);

    // Distance of each pixel to the nearest label change, to stay 2 mm inside rims.
    cv::Mat1b interior(R.height, R.width, uint8_t{255});
    for (int r = 0; r < R.height; ++r)
        for (int c = 0; c < R.width; ++c) {
            const uint16_t l = truth.labels.at<uint16_t>(r, c);
            if ((c + 1 < R.width && truth.labels.at<uint16_t>(r, c + 1) != l) ||
                (r + 1 < R.height && truth.labels.at<uint16_t>(r + 1, c) != l) ||
                (c > 0 && truth.labels.at<uint16_t>(r, c - 1) != l) ||
                (r > 0 && truth.labels.at<uint16_t>(r - 1, c) != l))
                interior(r, c) = 0;
        }
    cv::Mat1f dist;
    cv::distanceTransform(interior, dist, cv::DIST_L2, 3);
    const float inside_px = static_cast<float>(2.0 / R.mm_per_px_x);
    for (int r = 0; r < R.height; ++r)
        for (int c = 0; c < R.width; ++c) {
            const uint16_t l = truth.labels.at<uint16_t>(r, c);
            const float h = mosaic.height_mm.at<float>(r, c);
            const bool ok = std::isfinite(h) && std::abs(h - truth.height_mm(r, c)) <= 3.0f;
            if (l > 0 && dist(r, c) >= inside_px) {
                ++acc.cap_pixels;
                acc.cap_pixels_ok += ok;
                acc.cap_pixels_unknown += !std::isfinite(h);
            } else if (l == 0 && model.on_casing(R.x_of(c), R.y_of(r))) {
                ++acc.casing_pixels;
                acc.casing_pixels_ok += ok;
                acc.casing_pixels_unknown += !std::isfinite(h);
                if (dist(r, c) >= inside_px) {
                    ++acc.casing_clear_pixels;
                    acc.casing_clear_pixels_ok += ok;
                }
            }
        }

    // Where the mosaic shows each cap's top: the upper part of its dome
    // (within 30 % of the dome height of the true top), nearest blob to the
    // true centre. Only caps seen whole from above and inside the raster.
    std::vector<long> area(65536, 0);
    for (int r = 0; r < R.height; ++r)
        for (int c = 0; c < R.width; ++c)
            ++area[truth.labels.at<uint16_t>(r, c)];
    const double px_area = R.mm_per_px_x * R.mm_per_px_y;
    for (const sim::CapState& cap : scan.state.caps) {
        const double full = 3.14159265358979 * cap.radius_mm() * cap.radius_mm();
        if (area[static_cast<size_t>(cap.id)] * px_area < 0.9 * full)
            continue;
        const double reach = cap.radius_mm() + 25.0;
        const int c0 = static_cast<int>(std::floor(R.u_of(cap.x_mm - reach))), c1 = static_cast<int>(std::ceil(R.u_of(cap.x_mm + reach)));
        const int r0 = static_cast<int>(std::floor(R.v_of(cap.y_mm - reach))), r1 = static_cast<int>(std::ceil(R.v_of(cap.y_mm + reach)));
        if (c0 < 0 || r0 < 0 || c1 >= R.width || r1 >= R.height)
            continue;
        const double threshold = cap.top_mm - 0.3 * (cap.top_mm - cap.edge_mm);
        cv::Mat1b mask(r1 - r0 + 1, c1 - c0 + 1, uint8_t{0});
        for (int r = r0; r <= r1; ++r)
            for (int c = c0; c <= c1; ++c) {
                const float h = mosaic.height_mm.at<float>(r, c);
                mask(r - r0, c - c0) = std::isfinite(h) && h >= threshold && h <= cap.top_mm + 6.0 ? 255 : 0;
            }
        cv::Mat labels, stats, centroids;
        const int n = cv::connectedComponentsWithStats(mask, labels, stats, centroids, 8);
        double best = 1e9;
        for (int k = 1; k < n; ++k) {
            if (stats.at<int>(k, cv::CC_STAT_AREA) < 3)
                continue;
            const double x = R.x_of(c0 + centroids.at<double>(k, 0)), y = R.y_of(r0 + centroids.at<double>(k, 1));
            best = std::min(best, std::hypot(x - cap.x_mm, y - cap.y_mm));
        }
        acc.cap_centre_error_mm.push_back(best);
    }
    return acc;
}

} // namespace capwatch::app
