#include "capwatch/drivers/disparity_repair.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <array>
#include <cmath>
#include <vector>

namespace capwatch::drivers {

namespace {

bool valid(float d) { return !std::isnan(d); }

// Least squares d = a + b x + c y + k (x^2 + y^2) about the pit's centre: a
// dome when k < 0. A bowl (k > 0) is no cap top; then a plane.
struct DomeFit {
    double a = 0, b = 0, c = 0, k = 0;
    double at(double x, double y) const { return a + b * x + c * y + k * (x * x + y * y); }
};

DomeFit fit_dome(const std::vector<cv::Vec3d>& points) {
    cv::Mat1d design(static_cast<int>(points.size()), 4), value(static_cast<int>(points.size()), 1);
    for (int i = 0; i < design.rows; ++i) {
        const cv::Vec3d& p = points[static_cast<size_t>(i)];
        design(i, 0) = 1;
        design(i, 1) = p[0];
        design(i, 2) = p[1];
        design(i, 3) = p[0] * p[0] + p[1] * p[1];
        value(i) = p[2];
    }
    cv::Mat1d x;
    cv::solve(design, value, x, cv::DECOMP_SVD);
    if (x(3) > 0)
        cv::solve(design.colRange(0, 3), value, x, cv::DECOMP_SVD);
    DomeFit f;
    f.a = x(0);
    f.b = x(1);
    f.c = x(2);
    f.k = x.rows > 3 ? x(3) : 0.0;
    return f;
}

struct Sample {
    float value;
    float weight;
};

// The weighted median of s[0, n) by a three-way quickselect: expected O(n),
// where sorting a 121-sample window per pixel is what makes such filters slow.
float weighted_median(Sample* s, int n, float total) {
    const float half = 0.5f * total;
    float below = 0; // weight of the samples already known to lie below [lo, hi)
    int lo = 0, hi = n;
    while (hi - lo > 1) {
        const float a = s[lo].value, b = s[(lo + hi) / 2].value, c = s[hi - 1].value;
        const float pivot = std::max(std::min(a, b), std::min(std::max(a, b), c));
        // [lo, lt) < pivot, [lt, i) == pivot, [gt, hi) > pivot
        int lt = lo, i = lo, gt = hi;
        float w_less = 0, w_equal = 0;
        while (i < gt) {
            if (s[i].value < pivot) {
                w_less += s[i].weight;
                std::swap(s[lt++], s[i++]);
            } else if (s[i].value > pivot) {
                std::swap(s[i], s[--gt]);
            } else {
                w_equal += s[i++].weight;
            }
        }
        if (below + w_less >= half) {
            hi = lt;
        } else if (below + w_less + w_equal >= half) {
            return pivot;
        } else {
            below += w_less + w_equal;
            lo = gt;
        }
    }
    return s[lo].value;
}

} // namespace

long fill_specular_pits(cv::Mat1f& disparity, const cv::Mat1b& gray, const SpecularPitOptions& o) {
    CV_Assert(disparity.size() == gray.size());
    if (o.radius_px < 1 || disparity.empty())
        return 0;
    const cv::Mat1b has = disparity == disparity; // NaN is unequal to itself
    cv::Mat1f filled = disparity.clone();
    filled.setTo(0, ~has);
    const cv::Mat disk = cv::getStructuringElement(cv::MORPH_ELLIPSE, {2 * o.radius_px + 1, 2 * o.radius_px + 1});
    cv::Mat1f closed;
    cv::morphologyEx(filled, closed, cv::MORPH_CLOSE, disk);
    cv::Mat1b opened;
    cv::morphologyEx(gray, opened, cv::MORPH_OPEN, disk);
    cv::Mat scratch;
    const double bright = cv::threshold(gray, scratch, 0, 255, cv::THRESH_BINARY | cv::THRESH_OTSU);

    cv::Mat1b pit(disparity.size(), uchar(0));
    for (int y = 0; y < pit.rows; ++y)
        for (int x = 0; x < pit.cols; ++x)
            if (has(y, x) && closed(y, x) - disparity(y, x) > o.min_depth_px && gray(y, x) >= bright &&
                gray(y, x) - opened(y, x) > o.min_highlight_dn)
                pit(y, x) = 255;
    cv::Mat1i labels;
    cv::Mat stats, centroids;
    const int count = cv::connectedComponentsWithStats(pit, labels, stats, centroids, 8, CV_32S);
    // A crater's shallow edge is under min_depth_px and so outside the pit,
    // yet still low: the fit skips a guard band around each pit.
    cv::Mat1b near_pit;
    cv::dilate(pit, near_pit,
               cv::getStructuringElement(cv::MORPH_ELLIPSE, {2 * o.guard_px + 1, 2 * o.guard_px + 1}));

    long raised = 0;
    std::vector<cv::Vec3d> ring;
    const cv::Rect image(0, 0, disparity.cols, disparity.rows);
    for (int k = 1; k < count; ++k) {
        if (stats.at<int>(k, cv::CC_STAT_AREA) < 4)
            continue;
        const int pad = o.guard_px + o.ring_px;
        const cv::Rect box = cv::Rect(stats.at<int>(k, cv::CC_STAT_LEFT) - pad, stats.at<int>(k, cv::CC_STAT_TOP) - pad,
                                      stats.at<int>(k, cv::CC_STAT_WIDTH) + 2 * pad,
                                      stats.at<int>(k, cv::CC_STAT_HEIGHT) + 2 * pad) &
                              image;
        const double cx = centroids.at<double>(k, 0), cy = centroids.at<double>(k, 1);
        const double reach = std::max(box.width, box.height) / 2.0 + 1.0;
        float rim_level = 0; // what the closing fills the pit to: its rim
        for (int y = box.y; y < box.br().y; ++y)
            for (int x = box.x; x < box.br().x; ++x)
                if (labels(y, x) == k)
                    rim_level = std::max(rim_level, closed(y, x));
        // The cap around the pit: near it, not another pit, at about the
        // rim's level (the casing beside a small cap is well below it).
        ring.clear();
        for (int y = box.y; y < box.br().y; ++y)
            for (int x = box.x; x < box.br().x; ++x)
                if (!near_pit(y, x) && has(y, x) && std::hypot(x - cx, y - cy) <= reach &&
                    std::abs(disparity(y, x) - rim_level) <= o.same_cap_px)
                    ring.push_back({x - cx, y - cy, disparity(y, x)});
        if (ring.size() < 12)
            continue;
        const DomeFit dome = fit_dome(ring);
        for (int y = box.y; y < box.br().y; ++y)
            for (int x = box.x; x < box.br().x; ++x) {
                if (labels(y, x) != k)
                    continue;
                const float d = disparity(y, x);
                const float top = static_cast<float>(std::min(dome.at(x - cx, y - cy), d + o.max_raise_px));
                if (top > d) {
                    disparity(y, x) = top;
                    ++raised;
                }
            }
    }
    return raised;
}

cv::Mat1f guided_weighted_median(const cv::Mat1f& disparity, const cv::Mat1b& guide, int radius, int step,
                                 double sigma_dn) {
    CV_Assert(disparity.size() == guide.size() && radius >= 1 && step >= 1 && sigma_dn > 0);
    std::array<float, 256> weight_of_difference{};
    for (size_t i = 0; i < weight_of_difference.size(); ++i)
        weight_of_difference[i] = static_cast<float>(std::exp(-0.5 * (double(i) * double(i)) / (sigma_dn * sigma_dn)));
    cv::Mat1f out = disparity.clone();
    const int rows = disparity.rows, cols = disparity.cols;
    cv::parallel_for_(cv::Range(0, rows), [&](const cv::Range& range) {
        std::vector<Sample> window(static_cast<size_t>((2 * radius / step + 1) * (2 * radius / step + 1)));
        for (int y = range.start; y < range.end; ++y) {
            const int y0 = std::max(0, y - radius), y1 = std::min(rows - 1, y + radius);
            for (int x = 0; x < cols; ++x) {
                if (!valid(disparity(y, x)))
                    continue;
                const int centre = guide(y, x);
                const int x0 = std::max(0, x - radius), x1 = std::min(cols - 1, x + radius);
                int n = 0;
                float total = 0;
                for (int yy = y0 + (y - y0) % step; yy <= y1; yy += step) { // rows through the centre
                    const float* d = disparity.ptr<float>(yy);
                    const uchar* g = guide.ptr<uchar>(yy);
                    for (int xx = x0 + (x - x0) % step; xx <= x1; xx += step) {
                        if (!valid(d[xx]))
                            continue;
                        const float w = weight_of_difference[static_cast<size_t>(std::abs(g[xx] - centre))];
                        window[static_cast<size_t>(n++)] = {d[xx], w};
                        total += w;
                    }
                }
                out(y, x) = weighted_median(window.data(), n, total);
            }
        }
    });
    return out;
}

} // namespace capwatch::drivers
