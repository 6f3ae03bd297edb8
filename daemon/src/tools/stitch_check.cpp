#include "capwatch/daemon/tools/stitch_check.h"

#include "capwatch/sim/ground_truth.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>

namespace capwatch::app {
namespace {
// Casing is dark peat (gray ~50-90 under the panel), caps cream-white
// (~170-240): a gray above this on casing is cap colour.
constexpr int kCapBrightGray = 140;
constexpr float kDarkPeatAlbedo = 0.35f;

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
    cap_centre_offset_mm.insert(cap_centre_offset_mm.end(), o.cap_centre_offset_mm.begin(), o.cap_centre_offset_mm.end());
    cap_pixels += o.cap_pixels;
    cap_pixels_ok += o.cap_pixels_ok;
    casing_pixels += o.casing_pixels;
    casing_pixels_ok += o.casing_pixels_ok;
    cap_pixels_unknown += o.cap_pixels_unknown;
    casing_pixels_unknown += o.casing_pixels_unknown;
    casing_clear_pixels += o.casing_clear_pixels;
    casing_clear_pixels_ok += o.casing_clear_pixels_ok;
    casing_clear_bright += o.casing_clear_bright;
    casing_dark_pixels += o.casing_dark_pixels;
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
                    // Only where the casing is truly dark peat (lime specks
                    // are bright for real).
                    const cv::Vec3f albedo = model.casing_albedo(R.x_of(c), R.y_of(r));
                    if (albedo[0] + albedo[1] + albedo[2] < 3 * kDarkPeatAlbedo) {
                        ++acc.casing_dark_pixels;
                        const cv::Vec3b px = mosaic.rgb.at<cv::Vec3b>(r, c);
                        acc.casing_clear_bright += (px[0] + px[1] + px[2]) > 3 * kCapBrightGray;
                    }
                }
            }
        }

    // Where the mosaic shows each cap: its true dome (the height profile
    // within its outline) slid over the mosaic heights within 25 mm, best
    // squared difference, refined to sub-pixel. The whole shape locates the
    // top, so a touching neighbour cannot pull it. Only caps seen whole from
    // above (90 % of their area) and inside the raster count.
    std::vector<long> area(65536, 0);
    for (int r = 0; r < R.height; ++r)
        for (int c = 0; c < R.width; ++c)
            ++area[truth.labels.at<uint16_t>(r, c)];
    const double px_area = R.mm_per_px_x * R.mm_per_px_y;
    const double s = R.mm_per_px_x;
    cv::Mat1f heights = mosaic.height_mm.clone();
    cv::patchNaNs(heights, 0.0); // unknown reads as casing: it never helps a wrong fit
    for (const sim::CapState& cap : scan.state.caps) {
        const double full = 3.14159265358979 * cap.radius_mm() * cap.radius_mm();
        if (area[static_cast<size_t>(cap.id)] * px_area < 0.9 * full)
            continue;
        const int half = static_cast<int>(std::ceil(cap.radius_mm() * (1.0 + cap.elongation) / s)) + 1;
        const int search = static_cast<int>(std::ceil(25.0 / s));
        const int cc = static_cast<int>(std::lround(R.u_of(cap.x_mm))), rc = static_cast<int>(std::lround(R.v_of(cap.y_mm)));
        const cv::Rect window(cc - half - search, rc - half - search, 2 * (half + search) + 1, 2 * (half + search) + 1);
        if (window.x < 0 || window.y < 0 || window.x + window.width > R.width || window.y + window.height > R.height)
            continue;
        cv::Mat1f templ(2 * half + 1, 2 * half + 1, 0.0f);
        cv::Mat1f mask(templ.size(), 0.0f);
        for (int r = 0; r < templ.rows; ++r)
            for (int c = 0; c < templ.cols; ++c) {
                const double h = cap.height_at(R.x_of(cc - half + c), R.y_of(rc - half + r));
                if (h >= 0) {
                    templ(r, c) = static_cast<float>(h);
                    mask(r, c) = 1.0f;
                }
            }
        cv::Mat1f cost;
        cv::matchTemplate(heights(window), templ, cost, cv::TM_SQDIFF, mask);
        cv::Point at;
        cv::minMaxLoc(cost, nullptr, nullptr, &at, nullptr);
        auto refine = [](float lo, float mid, float hi) {
            const float d = lo - 2 * mid + hi;
            return d > 1e-9f ? std::clamp(0.5f * (lo - hi) / d, -0.5f, 0.5f) : 0.0f;
        };
        double dx = at.x - search, dy = at.y - search;
        if (at.x > 0 && at.x + 1 < cost.cols)
            dx += refine(cost(at.y, at.x - 1), cost(at.y, at.x), cost(at.y, at.x + 1));
        if (at.y > 0 && at.y + 1 < cost.rows)
            dy += refine(cost(at.y - 1, at.x), cost(at.y, at.x), cost(at.y + 1, at.x));
        // The template is the true dome sampled on the mosaic's own raster:
        // the shift that best fits it is how far the mosaic moved the cap.
        acc.cap_centre_error_mm.push_back(std::hypot(dx * s, dy * s));
        acc.cap_centre_offset_mm.emplace_back(dx * s, dy * s);
    }
    return acc;
}

} // namespace capwatch::app
