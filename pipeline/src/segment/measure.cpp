// Cap measurements: centre, diameters, height, flatness, hidden share and
// the sector outline, for all caps or only those a stage changed.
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

// --- measurements -------------------------------------------------------------

namespace {

// The farthest outer corner of the outline pixels in each sector around the
// cap centre. A sector no outline pixel falls in (a thin sliver of a cap
// seen at a steep angle) takes the mean of its neighbours, so the outline
// stays a closed star-shaped polygon.
std::vector<float> sector_radii(const std::vector<cv::Point>& outline, const CapMeasurement& m, const Raster& raster) {
    std::vector<float> r(static_cast<size_t>(kOutlineSectors), -1.0f);
    if (outline.empty())
        return {};
    const double sx = raster.mm_per_px_x, sy = raster.mm_per_px_y;
    for (const cv::Point& p : outline)
        for (const cv::Point2d corner : {cv::Point2d(p.x, p.y), cv::Point2d(p.x + 1, p.y), cv::Point2d(p.x, p.y + 1),
                                         cv::Point2d(p.x + 1, p.y + 1)}) {
            const double dx = raster.x0_mm + corner.x * sx - m.x_mm;
            const double dy = raster.y0_mm + corner.y * sy - m.y_mm;
            double a = std::atan2(dy, dx);
            if (a < 0)
                a += 2.0 * kPi;
            const int k = std::min(kOutlineSectors - 1, static_cast<int>(a / (2.0 * kPi) * kOutlineSectors));
            float& rk = r[static_cast<size_t>(k)];
            rk = std::max(rk, static_cast<float>(std::hypot(dx, dy)));
        }
    const std::vector<float> found = r;
    for (int k = 0; k < kOutlineSectors; ++k) {
        float& rk = r[static_cast<size_t>(k)];
        if (rk >= 0)
            continue;
        float sum = 0;
        int n = 0;
        for (int step = 1; step < kOutlineSectors && n == 0; ++step)
            for (const int j : {k - step, k + step}) {
                const float v = found[static_cast<size_t>((j + kOutlineSectors) % kOutlineSectors)];
                if (v >= 0) {
                    sum += v;
                    ++n;
                }
            }
        rk = n ? sum / static_cast<float>(n) : 0.0f;
    }
    return r;
}

} // namespace

namespace {

// The measurements of label `l` of `labels`, whose pixels lie in `box`
// (empty: none). Depends only on the label's own pixels and on which of
// their 4-neighbours are casing (0) or another cap (> 0).
CapMeasurement measure_one(const cv::Mat1i& labels, const cv::Mat1f& height, const Raster& raster, int l,
                           const cv::Rect& box) {
    CapMeasurement m;
    m.label = l;
    if (box.empty())
        return m;
    const double sx = raster.mm_per_px_x, sy = raster.mm_per_px_y;
    const cv::Rect all(0, 0, labels.cols, labels.rows);
    std::vector<float> heights, edge_heights;
    double cx = 0, cy = 0;
    // Outline points half way between an inside pixel and an outside
    // neighbour: the free ones (casing outside) trace the cap's true
    // edge; the ones against another cap are where it is hidden.
    std::vector<cv::Point2f> free_edge;
    std::vector<cv::Point> outline;
    int edge_total = 0, edge_hidden = 0;
    for (int y = box.y; y < box.y + box.height; ++y)
        for (int x = box.x; x < box.x + box.width; ++x) {
            if (labels(y, x) != l)
                continue;
            ++m.area_px;
            cx += x;
            cy += y;
            heights.push_back(height(y, x));
            const cv::Point nb[4] = {{x - 1, y}, {x + 1, y}, {x, y - 1}, {x, y + 1}};
            bool on_edge = false;
            for (const cv::Point& q : nb) {
                const int other = all.contains(q) ? labels(q.y, q.x) : 0;
                if (other == l)
                    continue;
                on_edge = true;
                ++edge_total;
                if (other > 0)
                    ++edge_hidden;
                else
                    free_edge.emplace_back(0.5f * static_cast<float>(x + q.x), 0.5f * static_cast<float>(y + q.y));
            }
            if (on_edge) {
                edge_heights.push_back(height(y, x));
                outline.emplace_back(x, y);
            }
        }
    cx /= m.area_px;
    cy /= m.area_px;
    m.centroid_x_mm = raster.x_of(cx);
    m.centroid_y_mm = raster.y_of(cy);
    m.area_mm2 = m.area_px * sx * sy;
    m.visible_diameter_mm = 2.0 * std::sqrt(m.area_mm2 / kPi);
    m.hidden_share = edge_total ? static_cast<double>(edge_hidden) / edge_total : 0.0;

    m.height_mm = cap_top_of(heights);
    m.outline_height_mm = median_of(edge_heights);

    // Feret from the hull of the outline pixels (their outer corners:
    // a 1 px mask is 1 px wide, not 0).
    if (!outline.empty()) {
        std::vector<cv::Point> hull;
        cv::convexHull(outline, hull);
        double feret2 = 0;
        for (size_t i = 0; i < hull.size(); ++i)
            for (size_t j = i + 1; j < hull.size(); ++j) {
                const double dx = (hull[i].x - hull[j].x) * sx, dy = (hull[i].y - hull[j].y) * sy;
                feret2 = std::max(feret2, dx * dx + dy * dy);
            }
        m.feret_mm = std::sqrt(feret2) + 0.5 * (sx + sy);
    }
    // 4 pi A / P^2. The perimeter is the crack length (pixel sides
    // between inside and outside) times pi/4, which is unbiased for the
    // smooth convex outlines of caps (a digital disc's crack length is
    // 8r, its perimeter 2 pi r).
    const double perimeter_mm = 0.25 * kPi * edge_total * 0.5 * (sx + sy);
    m.circularity = perimeter_mm > 0 ? std::min(1.0, 4.0 * kPi * m.area_mm2 / (perimeter_mm * perimeter_mm)) : 0.0;

    // The whole cap: an ellipse through the free outline when the cap is
    // partly hidden and enough of its edge shows; else the visible disc.
    m.x_mm = m.centroid_x_mm;
    m.y_mm = m.centroid_y_mm;
    m.diameter_mm = m.visible_diameter_mm;
    if (m.hidden_share > 0.05 && free_edge.size() >= 12 && m.hidden_share < 0.6) {
        const cv::RotatedRect e = cv::fitEllipse(free_edge);
        const double a = 0.5 * e.size.width * sx, b = 0.5 * e.size.height * sy;
        const double d = 2.0 * std::sqrt(std::max(0.0, a * b));
        const double ratio = std::max(a, b) / std::max(1e-9, std::min(a, b));
        // Accept a plausible whole cap: larger than what shows, not wildly so.
        if (std::isfinite(d) && ratio < 1.6 && d >= m.visible_diameter_mm && d < 1.6 * m.visible_diameter_mm) {
            m.diameter_mm = d;
            m.x_mm = raster.x_of(e.center.x);
            m.y_mm = raster.y_of(e.center.y);
        }
    }
    m.flatness = flatness_of(m);
    m.outline_radius_mm = sector_radii(outline, m, raster);
    return m;
}

} // namespace

namespace detail {

void remeasure(Segmentation& seg, const std::vector<int>& changed, const cv::Mat1b& touched, const Raster& raster) {
    const cv::Mat1i labels = seg.labels;
    const int count = max_label(labels);
    std::vector<char> redo(static_cast<size_t>(count) + 1, 0);
    for (const int l : changed)
        redo[static_cast<size_t>(l)] = 1;
    if (!touched.empty())
        for (int y = 0; y < labels.rows; ++y)
            for (int x = 0; x < labels.cols; ++x) {
                if (!touched(y, x))
                    continue;
                const cv::Point nb[4] = {{x - 1, y}, {x + 1, y}, {x, y - 1}, {x, y + 1}};
                for (const cv::Point& q : nb)
                    if (q.x >= 0 && q.y >= 0 && q.x < labels.cols && q.y < labels.rows)
                        redo[static_cast<size_t>(labels(q.y, q.x))] = 1;
            }
    const LabelBoxes boxes = label_boxes(labels, count);
    seg.caps.resize(static_cast<size_t>(count));
    for (int l = 1; l <= count; ++l)
        if (redo[static_cast<size_t>(l)] || seg.caps[static_cast<size_t>(l - 1)].label != l)
            seg.caps[static_cast<size_t>(l - 1)] = measure_one(labels, seg.height, raster, l, boxes.box[static_cast<size_t>(l)]);
}

} // namespace detail

std::vector<CapMeasurement> measure_caps(const cv::Mat& labels_in, const cv::Mat1f& height, const Raster& raster) {
    std::vector<CapMeasurement> caps;
    if (labels_in.empty())
        return caps;
    const cv::Mat1i labels = labels_in;
    const int count = max_label(labels);
    if (count <= 0)
        return caps;
    const LabelBoxes boxes = label_boxes(labels, count);
    caps.reserve(static_cast<size_t>(count));
    for (int l = 1; l <= count; ++l)
        caps.push_back(measure_one(labels, height, raster, l, boxes.box[static_cast<size_t>(l)]));
    return caps;
}

} // namespace capwatch::pipeline
