// Label bookkeeping shared by every stage: compaction, boxes, cleaning.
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

namespace capwatch::pipeline::detail {

int compact_labels(cv::Mat1i& labels, const std::vector<int>& map_in) {
    double hi = 0;
    cv::minMaxLoc(labels, nullptr, &hi);
    const auto top = static_cast<size_t>(std::max(0.0, hi));
    std::vector<int> mapped(top + 1, 0);
    for (size_t l = 1; l <= top; ++l)
        mapped[l] = map_in.empty() ? static_cast<int>(l) : map_in[l];
    int mapped_top = 0;
    for (const int m : mapped)
        mapped_top = std::max(mapped_top, m);
    std::vector<int> used(static_cast<size_t>(mapped_top) + 1, 0);
    for (int y = 0; y < labels.rows; ++y) {
        const int* row = labels.ptr<int>(y);
        for (int x = 0; x < labels.cols; ++x)
            if (row[x] > 0 && mapped[static_cast<size_t>(row[x])] > 0)
                used[static_cast<size_t>(mapped[static_cast<size_t>(row[x])])] = 1;
    }
    int next = 0;
    for (int& u : used)
        u = u ? ++next : 0;
    for (int y = 0; y < labels.rows; ++y) {
        int* row = labels.ptr<int>(y);
        for (int x = 0; x < labels.cols; ++x)
            row[x] = row[x] > 0 ? used[static_cast<size_t>(std::max(0, mapped[static_cast<size_t>(row[x])]))] : 0;
    }
    return next;
}

LabelBoxes label_boxes(const cv::Mat1i& labels, int count) {
    LabelBoxes b;
    std::vector<int> x0(static_cast<size_t>(count) + 1, INT32_MAX), y0 = x0, x1(static_cast<size_t>(count) + 1, -1),
        y1 = x1;
    b.area.assign(static_cast<size_t>(count) + 1, 0);
    for (int y = 0; y < labels.rows; ++y) {
        const int* row = labels.ptr<int>(y);
        for (int x = 0; x < labels.cols; ++x) {
            const auto l = static_cast<size_t>(row[x]);
            if (!l)
                continue;
            x0[l] = std::min(x0[l], x);
            x1[l] = std::max(x1[l], x);
            y0[l] = std::min(y0[l], y);
            y1[l] = std::max(y1[l], y);
            ++b.area[l];
        }
    }
    b.box.resize(static_cast<size_t>(count) + 1);
    for (size_t l = 1; l < b.box.size(); ++l)
        if (x1[l] >= 0)
            b.box[l] = cv::Rect(x0[l], y0[l], x1[l] - x0[l] + 1, y1[l] - y0[l] + 1);
    return b;
}

double solidity_of(const cv::Mat1b& mask) {
    std::vector<std::vector<cv::Point>> contours;
    cv::findContours(mask, contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_SIMPLE);
    if (contours.size() != 1)
        return 0.0;
    std::vector<cv::Point> hull;
    cv::convexHull(contours[0], hull);
    const double hull_area = cv::contourArea(hull);
    return hull_area > 0 ? cv::contourArea(contours[0]) / hull_area : 0.0;
}

int max_label(const cv::Mat1i& labels) {
    double hi = 0;
    cv::minMaxLoc(labels, nullptr, &hi);
    return std::max(0, static_cast<int>(hi));
}

int min_cap_px(const Raster& raster, const SegmentConfig& config) {
    const double mm_per_px = std::sqrt(raster.mm_per_px_x * raster.mm_per_px_y);
    return std::max(1, static_cast<int>(std::lround(config.min_cap_area_mm2 / (mm_per_px * mm_per_px))));
}

Raster sub_raster(const Raster& raster, const cv::Rect& box) {
    Raster r = raster;
    r.x0_mm += box.x * raster.mm_per_px_x;
    r.y0_mm += box.y * raster.mm_per_px_y;
    r.width = box.width;
    r.height = box.height;
    return r;
}

int clean_labels(cv::Mat1i& labels, int min_px) {
    const int count = max_label(labels);
    if (count <= 0)
        return 0;
    const LabelBoxes boxes = label_boxes(labels, count);
    for (int l = 1; l <= count; ++l) {
        const cv::Rect box = boxes.box[static_cast<size_t>(l)];
        if (box.empty())
            continue;
        // One pixel of margin so the outside is connected around the piece.
        const cv::Rect outer = (box + cv::Size(2, 2) - cv::Point(1, 1)) & cv::Rect(0, 0, labels.cols, labels.rows);
        cv::Mat1i roi = labels(outer);
        cv::Mat1b mine = roi == l;
        cv::Mat1i cc;
        cv::Mat stats, centroids;
        const int n = cv::connectedComponentsWithStats(mine, cc, stats, centroids, 8, CV_32S);
        int best = 0, best_area = 0;
        for (int k = 1; k < n; ++k)
            if (stats.at<int>(k, cv::CC_STAT_AREA) > best_area) {
                best_area = stats.at<int>(k, cv::CC_STAT_AREA);
                best = k;
            }
        const bool keep = best_area >= min_px;
        // Holes: free pixels of the box not connected to its border.
        cv::Mat1b piece = cc == best;
        cv::Mat1b outside = piece == 0;
        cv::Mat1b padded;
        cv::copyMakeBorder(outside, padded, 1, 1, 1, 1, cv::BORDER_CONSTANT, 255);
        cv::floodFill(padded, cv::Point(0, 0), 0);
        const cv::Mat1b holes = padded(cv::Rect(1, 1, outside.cols, outside.rows));
        for (int y = 0; y < roi.rows; ++y)
            for (int x = 0; x < roi.cols; ++x) {
                int& v = roi(y, x);
                if (v == l && (!keep || !piece(y, x)))
                    v = 0;
                else if (keep && v == 0 && holes(y, x))
                    v = l;
            }
    }
    return compact_labels(labels);
}

void check_inputs(const cv::Mat& rgb, const cv::Mat& height) {
    if (!rgb.empty() && rgb.type() != CV_8UC3)
        throw std::invalid_argument("segment: mosaic RGB must be CV_8UC3");
    if (!height.empty() && height.type() != CV_32FC1)
        throw std::invalid_argument("segment: mosaic height must be CV_32FC1");
    if (rgb.size() != height.size())
        throw std::invalid_argument("segment: mosaic RGB and height differ in size");
}

} // namespace capwatch::pipeline::detail
