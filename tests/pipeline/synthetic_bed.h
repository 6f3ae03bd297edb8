#pragma once
// Procedural orthographic mosaics for the segmentation tests: domes on a
// textured casing, optional bin rims and depth noise, drawn straight on the
// bed raster (so the truth is exact and no renderer is involved).

#include "capwatch/pipeline/geometry.h"

#include <opencv2/core.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <random>
#include <vector>

namespace capwatch::testing {

struct Dome {
    double x_mm, y_mm;      // centre, bed mm
    double diameter_mm;
    double top_mm;          // top above the casing
    double edge_mm;         // height of the cap's rim above the casing
};

struct SyntheticBed {
    double width_mm = 200, height_mm = 200;
    double mm_per_px = 1.0;
    std::vector<Dome> domes;
    std::vector<cv::Rect2d> rims;   // level strips at rim_height_mm, bed mm
    double rim_height_mm = 40.0;
    double noise_mm = 0.0;          // per-pixel height noise (sd)
    double casing_tilt_x = 0.0;     // mm of casing rise per mm of x (a tilted rig)
    uint32_t seed = 7;
};

struct SyntheticMosaic {
    cv::Mat rgb;          // CV_8UC3
    cv::Mat height;       // CV_32FC1 above the (untilted) plane; NaN nowhere
    cv::Mat truth;        // CV_32S: 1 + index of the dome seen from above, 0 elsewhere
    pipeline::Raster raster;
};

inline SyntheticMosaic render_bed(const SyntheticBed& bed) {
    SyntheticMosaic m;
    const int w = static_cast<int>(std::lround(bed.width_mm / bed.mm_per_px));
    const int h = static_cast<int>(std::lround(bed.height_mm / bed.mm_per_px));
    m.raster = {0.0, 0.0, bed.mm_per_px, bed.mm_per_px, w, h};
    m.rgb = cv::Mat(h, w, CV_8UC3);
    m.height = cv::Mat(h, w, CV_32FC1);
    m.truth = cv::Mat::zeros(h, w, CV_32S);
    std::mt19937 rng(bed.seed);
    std::normal_distribution<double> noise(0.0, 1.0);
    std::uniform_int_distribution<int> speck(0, 99);
    for (int v = 0; v < h; ++v)
        for (int u = 0; u < w; ++u) {
            const double x = m.raster.x_of(u), y = m.raster.y_of(v);
            // Casing: brown peat, a few lime specks, a small relief.
            double z = 0.6 * std::sin(x / 17.0) * std::cos(y / 23.0) + bed.casing_tilt_x * x;
            cv::Vec3b colour = speck(rng) == 0 ? cv::Vec3b(200, 205, 210) : cv::Vec3b(40, 62, 92);
            int id = 0;
            for (const cv::Rect2d& r : bed.rims)
                if (r.contains({x, y})) {
                    z = bed.rim_height_mm;
                    colour = cv::Vec3b(215, 215, 210);
                }
            for (size_t i = 0; i < bed.domes.size(); ++i) {
                const Dome& d = bed.domes[i];
                const double r = 0.5 * d.diameter_mm;
                const double q2 = ((x - d.x_mm) * (x - d.x_mm) + (y - d.y_mm) * (y - d.y_mm)) / (r * r);
                if (q2 > 1.0)
                    continue;
                const double hz = d.edge_mm + (d.top_mm - d.edge_mm) * std::sqrt(1.0 - q2);
                if (hz > z) {
                    z = hz;
                    id = static_cast<int>(i) + 1;
                    // White cap, shaded toward its edge.
                    const auto shade = static_cast<uint8_t>(std::clamp(235.0 - 90.0 * q2, 0.0, 255.0));
                    colour = cv::Vec3b(static_cast<uint8_t>(shade - 15), static_cast<uint8_t>(shade - 5), shade);
                }
            }
            m.height.at<float>(v, u) = static_cast<float>(z + bed.noise_mm * noise(rng));
            m.rgb.at<cv::Vec3b>(v, u) = colour;
            m.truth.at<int>(v, u) = id;
        }
    return m;
}

// Pixels of `label` in `labels` that are dome `id` in `truth`, over the union.
inline double iou_of(const cv::Mat& labels, int label, const cv::Mat& truth, int id) {
    long inter = 0, uni = 0;
    for (int v = 0; v < labels.rows; ++v)
        for (int u = 0; u < labels.cols; ++u) {
            const bool a = labels.at<int>(v, u) == label, b = truth.at<int>(v, u) == id;
            inter += a && b;
            uni += a || b;
        }
    return uni ? double(inter) / double(uni) : 0.0;
}

// The label covering most of dome `id`.
inline int label_on(const cv::Mat& labels, const cv::Mat& truth, int id) {
    std::vector<long> count;
    for (int v = 0; v < labels.rows; ++v)
        for (int u = 0; u < labels.cols; ++u)
            if (truth.at<int>(v, u) == id) {
                const int l = labels.at<int>(v, u);
                if (l >= static_cast<int>(count.size()))
                    count.resize(static_cast<size_t>(l) + 1, 0);
                ++count[static_cast<size_t>(l)];
            }
    int best = 0;
    long best_count = 0;
    for (size_t l = 1; l < count.size(); ++l)
        if (count[l] > best_count) {
            best = static_cast<int>(l);
            best_count = count[l];
        }
    return best;
}

} // namespace capwatch::testing
