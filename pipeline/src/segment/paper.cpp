// The RD-GuideNet paper's method: depth-peak markers, radial gradient
// boundaries and overlap resolution (paper Sec. 2.3-2.4).
#include "internal.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <map>
#include <queue>
#include <cstdio>
#include <cmath>
#include <numeric>
#include <stdexcept>
#include <unordered_map>

namespace capwatch::pipeline {
using namespace detail;

// --- RD-GuideNet markers (paper Sec. 2.3.2) -------------------------------------

std::vector<cv::Point> depth_peak_markers(const cv::Mat1f& height, const cv::Mat1b& foreground, double mm_per_px,
                                          const SegmentConfig& config) {
    std::vector<cv::Point> markers;
    if (height.empty())
        return markers;
    // Gaussian-weighted window with a stride: a blur sampled every `stride` px.
    const int window = odd_at_least_3(config.peak_window_mm / mm_per_px);
    const int stride = std::max(1, static_cast<int>(std::lround(config.peak_stride_mm / mm_per_px)));
    cv::Mat1f blurred;
    cv::GaussianBlur(height, blurred, cv::Size(window, window), 0.0);
    const int gw = (height.cols + stride - 1) / stride, gh = (height.rows + stride - 1) / stride;
    cv::Mat1f response(gh, gw);
    cv::Mat1b cell_fg(gh, gw);
    for (int j = 0; j < gh; ++j)
        for (int i = 0; i < gw; ++i) {
            const int y = std::min(height.rows - 1, j * stride), x = std::min(height.cols - 1, i * stride);
            response(j, i) = foreground(y, x) ? blurred(y, x) : 0.0f;
            cell_fg(j, i) = foreground(y, x);
        }
    // Bilateral smoothing keeps the steps at cap edges while calming the tops.
    cv::Mat1f smoothed;
    cv::bilateralFilter(response, smoothed, 5, 2.0, 2.0);

    // High-elevation regions: cells that stand above the mean response of
    // a window as wide as the largest cap. (The paper leaves the threshold
    // open; a global one, Otsu's included, keeps only the tallest caps and
    // joins touching ones, whose crease lies above it.)
    double hi = 0;
    cv::minMaxLoc(smoothed, nullptr, &hi);
    if (hi <= 0.0)
        return markers;
    const int cap_cells = odd_at_least_3(0.5 * config.max_cap_diameter_mm / mm_per_px / stride);
    cv::Mat1f local_mean;
    cv::boxFilter(smoothed, local_mean, CV_32F, cv::Size(cap_cells, cap_cells), cv::Point(-1, -1), true,
                  cv::BORDER_REPLICATE);
    // ... and above the casing: a lime speck is bright but not a cap.
    cv::Mat1b high = (smoothed > local_mean) & (smoothed > config.min_cap_edge_mm) & (cell_fg > 0);
    cv::Mat1i cc;
    const int n = cv::connectedComponents(high, cc, 8, CV_32S);
    std::vector<float> best(static_cast<size_t>(n), -1e9f);
    std::vector<cv::Point> at(static_cast<size_t>(n));
    for (int j = 0; j < gh; ++j)
        for (int i = 0; i < gw; ++i) {
            const auto c = static_cast<size_t>(cc(j, i));
            if (c && smoothed(j, i) > best[c]) {
                best[c] = smoothed(j, i);
                at[c] = {i, j};
            }
        }
    // The highest pixel of each region, on the full raster.
    struct Peak {
        cv::Point p;
        float h;
    };
    std::vector<Peak> peaks;
    for (size_t c = 1; c < static_cast<size_t>(n); ++c) {
        const cv::Rect cell(at[c].x * stride - stride / 2, at[c].y * stride - stride / 2, stride + 1, stride + 1);
        const cv::Rect r = cell & cv::Rect(0, 0, height.cols, height.rows);
        cv::Point local;
        double top = 0;
        cv::minMaxLoc(blurred(r), nullptr, &top, nullptr, &local);
        peaks.push_back({r.tl() + local, static_cast<float>(top)});
    }
    // Proximity filter: the higher of two markers closer than the separation wins.
    std::sort(peaks.begin(), peaks.end(), [](const Peak& a, const Peak& b) { return a.h > b.h; });
    const double sep2 = std::pow(config.min_marker_separation_mm / mm_per_px, 2);
    for (const Peak& pk : peaks) {
        bool near = false;
        for (const cv::Point& m : markers) {
            const cv::Point d = m - pk.p;
            near |= d.x * d.x + d.y * d.y < sep2;
        }
        if (!near)
            markers.push_back(pk.p);
    }
    return markers;
}

// --- radial gradient boundary (paper Eq. 5, Fig. 7) -----------------------------

namespace {

// Chebyshev distance: ring index of an offset.
int ring_of(int dx, int dy) { return std::max(std::abs(dx), std::abs(dy)); }

// The outward gradient of pixel (x, y) on ring r of `patch` (centre c): the
// mean over its 8 neighbours on ring r+1 of D(p) - D(q), floored at 0.
double outward_gradient(const cv::Mat1f& patch, cv::Point c, int x, int y) {
    const int r = ring_of(x - c.x, y - c.y);
    double sum = 0;
    int count = 0;
    for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx) {
            const int qx = x + dx, qy = y + dy;
            if ((dx == 0 && dy == 0) || qx < 0 || qy < 0 || qx >= patch.cols || qy >= patch.rows)
                continue;
            if (ring_of(qx - c.x, qy - c.y) != r + 1)
                continue;
            sum += patch(y, x) - patch(qy, qx);
            ++count;
        }
    return count ? std::max(0.0, sum / count) : 0.0;
}

// Min-max normalised patch of `height` around `centre` (outside the raster: 0).
cv::Mat1f normalised_patch(const cv::Mat1f& height, cv::Point centre, int radius) {
    const int side = 2 * radius + 1;
    cv::Mat1f patch = cv::Mat1f::zeros(side, side);
    const cv::Rect want(centre.x - radius, centre.y - radius, side, side);
    const cv::Rect have = want & cv::Rect(0, 0, height.cols, height.rows);
    if (have.empty())
        return patch;
    height(have).copyTo(patch(have - want.tl()));
    double lo = 0, hi = 0;
    cv::minMaxLoc(patch, &lo, &hi);
    if (hi - lo > 1e-6)
        patch = (patch - lo) / (hi - lo);
    return patch;
}

} // namespace

std::vector<double> ring_gradient_profile(const cv::Mat1f& patch) {
    const int radius = std::min(patch.cols, patch.rows) / 2;
    const cv::Point c(patch.cols / 2, patch.rows / 2);
    std::vector<double> g(static_cast<size_t>(std::max(radius, 1)), 0.0);
    for (int r = 1; r < radius; ++r) {
        double sum = 0;
        int count = 0;
        for (int y = c.y - r; y <= c.y + r; ++y)
            for (int x = c.x - r; x <= c.x + r; ++x) {
                if (ring_of(x - c.x, y - c.y) != r)
                    continue;
                sum += outward_gradient(patch, c, x, y);
                ++count;
            }
        g[static_cast<size_t>(r)] = count ? sum / count : 0.0;
    }
    return g;
}

std::vector<RayBoundary> radial_boundary(const cv::Mat1f& height, cv::Point marker, int radius_px, int directions,
                                         double rise_mm) {
    std::vector<RayBoundary> rays(static_cast<size_t>(std::max(directions, 0)));
    if (height.empty() || radius_px < 2)
        return rays;
    const cv::Mat1f patch = normalised_patch(height, marker, radius_px);
    double lo = 0, hi = 0;
    {
        const cv::Rect want(marker.x - radius_px, marker.y - radius_px, 2 * radius_px + 1, 2 * radius_px + 1);
        const cv::Rect have = want & cv::Rect(0, 0, height.cols, height.rows);
        if (!have.empty())
            cv::minMaxLoc(height(have), &lo, &hi);
    }
    const double span_mm = std::max(hi - lo, 1e-6);
    const cv::Point c(radius_px, radius_px);
    // Ring G(r) of Eq. 5 is the fallback for rays that find no descent.
    const std::vector<double> ring_g = ring_gradient_profile(patch);
    const double ring_best = static_cast<double>(std::max_element(ring_g.begin(), ring_g.end()) - ring_g.begin());

    for (int k = 0; k < directions; ++k) {
        RayBoundary& ray = rays[static_cast<size_t>(k)];
        ray.angle_rad = 2.0 * kPi * k / directions;
        const double dx = std::cos(ray.angle_rad), dy = std::sin(ray.angle_rad);
        const double to_ring = 1.0 / std::max(std::abs(dx), std::abs(dy)); // unit ring step along the ray
        std::vector<double> g(static_cast<size_t>(radius_px), 0.0), d(static_cast<size_t>(radius_px), 0.0);
        int last = 0;
        double start = -1.0, lowest = 1e9;
        for (int r = 1; r < radius_px; ++r) {
            const int x = c.x + static_cast<int>(std::lround(r * dx * to_ring));
            const int y = c.y + static_cast<int>(std::lround(r * dy * to_ring));
            d[static_cast<size_t>(r)] = patch(y, x);
            g[static_cast<size_t>(r)] = outward_gradient(patch, c, x, y);
            last = r;
            if (start < 0)
                start = patch(y, x);
            lowest = std::min(lowest, static_cast<double>(patch(y, x)));
            // Fig. 7: past the descent the depth rises again: a touching
            // neighbour. (Near the marker the ray may climb to the true top
            // first; that is not a neighbour.)
            const bool descended = (start - lowest) * span_mm > 2.0 * rise_mm;
            if (descended && (patch(y, x) - lowest) * span_mm > rise_mm)
                break;
        }
        // Pass (a): the two steepest descents (local maxima of g) before the stop.
        double best = 0, second = 0;
        int best_r = 0, second_r = 0;
        for (int r = 1; r <= last; ++r) {
            const double v = g[static_cast<size_t>(r)];
            const double before = r > 1 ? g[static_cast<size_t>(r - 1)] : 0.0;
            const double after = r < last ? g[static_cast<size_t>(r + 1)] : 0.0;
            if (v <= 0.0 || v < before || v < after)
                continue;
            if (v > best) {
                second = best;
                second_r = best_r;
                best = v;
                best_r = r;
            } else if (v > second) {
                second = v;
                second_r = r;
            }
        }
        // The boundary lies between the last cap pixel and the first outside.
        const double r_px = best_r ? best_r + 0.5 : ring_best + 0.5;
        ray.radius_px = r_px * to_ring;
        ray.backup_px = second_r ? (second_r + 0.5) * to_ring : 0.0;
    }
    return rays;
}

std::vector<cv::Point2f> refine_boundary(const std::vector<RayBoundary>& rays, cv::Point marker, double deviation_px,
                                         int neighbours, double sigma) {
    const int n = static_cast<int>(rays.size());
    std::vector<double> radius(rays.size());
    for (size_t i = 0; i < rays.size(); ++i)
        radius[i] = rays[i].radius_px;
    // Pass (b): against the mean of the contour neighbours either side.
    std::vector<double> refined = radius;
    const int half = std::max(1, neighbours / 2);
    for (int i = 0; i < n; ++i) {
        double sum = 0;
        int count = 0;
        for (int k = -half; k <= half; ++k) {
            const double r = radius[static_cast<size_t>(((i + k) % n + n) % n)];
            if (k != 0 && r > 0) {
                sum += r;
                ++count;
            }
        }
        if (!count)
            continue;
        const double mean = sum / count;
        auto& r = refined[static_cast<size_t>(i)];
        if (std::abs(r - mean) > deviation_px) {
            const double b = rays[static_cast<size_t>(i)].backup_px;
            r = b > 0 && std::abs(b - mean) <= deviation_px ? b : 0.0;
        }
    }
    std::vector<cv::Point2f> points;
    for (int i = 0; i < n; ++i) {
        const double r = refined[static_cast<size_t>(i)];
        if (r <= 0)
            continue;
        const double a = rays[static_cast<size_t>(i)].angle_rad;
        points.emplace_back(static_cast<float>(marker.x + r * std::cos(a)), static_cast<float>(marker.y + r * std::sin(a)));
    }
    if (points.size() < 3)
        return points;
    // Pass (c): radii about the centroid beyond `sigma` SDs are outliers.
    cv::Point2f centroid(0, 0);
    for (const auto& p : points)
        centroid += p * (1.0f / static_cast<float>(points.size()));
    std::vector<double> dist;
    for (const auto& p : points)
        dist.push_back(cv::norm(p - centroid));
    const double mean = std::accumulate(dist.begin(), dist.end(), 0.0) / static_cast<double>(dist.size());
    double var = 0;
    for (const double d : dist)
        var += (d - mean) * (d - mean);
    const double sd = std::sqrt(var / static_cast<double>(dist.size()));
    std::vector<cv::Point2f> kept;
    for (size_t i = 0; i < points.size(); ++i)
        if (std::abs(dist[i] - mean) <= sigma * sd + 1e-9)
            kept.push_back(points[i]);
    return kept;
}

// --- overlap resolution (paper Sec. 2.4) ----------------------------------------

cv::Mat resolve_overlaps(const std::vector<InstanceMask>& masks, cv::Size size, const cv::Mat1f& smoothed_height,
                         int speck_px) {
    cv::Mat1i labels = cv::Mat1i::zeros(size);
    if (size.area() == 0 || masks.empty())
        return labels;
    cv::Mat1b count = cv::Mat1b::zeros(size);
    const cv::Rect all(0, 0, size.width, size.height);
    for (size_t i = 0; i < masks.size(); ++i) {
        const cv::Rect box = masks[i].box & all;
        for (int y = box.y; y < box.y + box.height; ++y)
            for (int x = box.x; x < box.x + box.width; ++x)
                if (masks[i].mask(y - masks[i].box.y, x - masks[i].box.x)) {
                    count(y, x) = static_cast<uint8_t>(std::min(255, count(y, x) + 1));
                    labels(y, x) = static_cast<int>(i) + 1;
                }
    }
    // Pixels claimed once keep their label; the overlap starts free.
    cv::Mat1b overlap = count > 1;
    labels.setTo(0, overlap);
    const auto claims = [&](int index, int label) {
        const InstanceMask& m = masks[static_cast<size_t>(label - 1)];
        const cv::Point p(index % size.width, index / size.width);
        return m.box.contains(p) && m.mask(p.y - m.box.y, p.x - m.box.x) != 0;
    };
    // The Sobel ridge map of the smoothed depth: basins meet on its ridges.
    cv::Mat1f gx, gy, ridge;
    cv::Sobel(smoothed_height, gx, CV_32F, 1, 0, 3);
    cv::Sobel(smoothed_height, gy, CV_32F, 0, 1, 3);
    cv::magnitude(gx, gy, ridge);
    PriorityFlood flood(ridge, 0.05f);
    flood.run(labels, [&](int q, int l) { return overlap.ptr<uint8_t>(0)[q] && claims(q, l); },
              [](int, int, int, int) {});
    // Overlap no claimant reached (an instance wholly inside another): the last claimant.
    for (size_t i = 0; i < masks.size(); ++i) {
        const cv::Rect box = masks[i].box & all;
        for (int y = box.y; y < box.y + box.height; ++y)
            for (int x = box.x; x < box.x + box.width; ++x)
                if (overlap(y, x) && labels(y, x) == 0 && masks[i].mask(y - masks[i].box.y, x - masks[i].box.x))
                    labels(y, x) = -static_cast<int>(i) - 1;
    }
    labels = cv::abs(labels);
    clean_labels(labels, speck_px);
    return labels;
}


// --- the paper's method, end to end -------------------------------------------

namespace detail {

cv::Mat segment_rd_guidenet(const Preprocessed& pre, double mm_per_px, const SegmentConfig& config,
                            const StageHook& hook, Segmentation& out) {
    const cv::Size size = pre.height.size();
    // Sec. 2.3.1: every background pixel takes the background's level.
    cv::Mat1f height = cv::Mat1f::zeros(size);
    pre.height.copyTo(height, pre.otsu);
    const std::vector<cv::Point> markers = depth_peak_markers(height, pre.otsu, mm_per_px, config);
    out.markers = static_cast<int>(markers.size());
    if (hook)
        hook("markers");
    // The patch holds the largest cap (paper: 23x23 px at 0.925 px/mm).
    const int radius = std::max(2, static_cast<int>(std::lround(0.5 * config.max_cap_diameter_mm / mm_per_px)));
    std::vector<InstanceMask> masks;
    for (const cv::Point& m : markers) {
        const auto rays = radial_boundary(height, m, radius, config.boundary_directions, config.boundary_rise_mm);
        const auto points = refine_boundary(rays, m, config.refine_deviation_mm / mm_per_px, config.refine_neighbours,
                                            config.refine_sigma);
        if (points.size() < 3) {
            ++out.rejected;
            continue;
        }
        std::vector<cv::Point> hull;
        std::vector<cv::Point> ipoints;
        for (const auto& p : points)
            ipoints.emplace_back(static_cast<int>(std::lround(p.x)), static_cast<int>(std::lround(p.y)));
        cv::convexHull(ipoints, hull);
        const cv::Rect box = cv::boundingRect(hull) & cv::Rect(0, 0, size.width, size.height);
        if (box.empty()) {
            ++out.rejected;
            continue;
        }
        InstanceMask im{box, cv::Mat1b::zeros(box.size())};
        for (auto& p : hull)
            p -= box.tl();
        cv::fillConvexPoly(im.mask, hull, 255);
        // Restricted to the Otsu foreground.
        im.mask &= pre.otsu(box);
        masks.push_back(std::move(im));
    }
    if (hook)
        hook("boundaries");
    cv::Mat1f smoothed;
    cv::GaussianBlur(height, smoothed, cv::Size(5, 5), 0.0);
    const int speck_px = static_cast<int>(std::lround(config.speck_area_mm2 / (mm_per_px * mm_per_px)));
    cv::Mat labels = resolve_overlaps(masks, size, smoothed, std::max(1, speck_px));
    if (hook)
        hook("overlaps");
    return labels;
}

} // namespace detail

} // namespace capwatch::pipeline
