// The entry point: input checks, the shared preprocessing (paper Sec. 2.3.1)
// and the choice of method.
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

const char* to_string(SegmentMethod method) {
    return method == SegmentMethod::RdGuideNet ? "rd-guidenet" : "watershed";
}

// --- preprocessing (paper Sec. 2.3.1) ------------------------------------------

Preprocessed preprocess(const cv::Mat& rgb, const cv::Mat& height_mm, const SegmentConfig& config,
                        std::vector<std::string>* warnings) {
    check_inputs(rgb, height_mm);
    Preprocessed pre;
    const cv::Size size = rgb.size();
    pre.height = cv::Mat1f::zeros(size);
    pre.valid = cv::Mat1b::zeros(size);
    pre.otsu = cv::Mat1b::zeros(size);
    pre.casing_plane = cv::Vec3d(0, 0, 0);
    if (size.area() == 0)
        return pre;
    auto warn = [&](std::string text) {
        if (warnings)
            warnings->push_back(std::move(text));
    };
    cv::cvtColor(rgb, pre.gray, cv::COLOR_BGR2GRAY);
    for (int y = 0; y < size.height; ++y) {
        const float* h = height_mm.ptr<float>(y);
        uint8_t* v = pre.valid.ptr<uint8_t>(y);
        for (int x = 0; x < size.width; ++x)
            v[x] = std::isfinite(h[x]) ? 255 : 0;
    }
    const int valid_px = cv::countNonZero(pre.valid);
    if (valid_px == 0)
        warn("the mosaic has no depth at all: no cap can be told from the casing");

    // Otsu over the whole mosaic's luminance, as the paper does.
    double lo = 0, hi = 0;
    cv::minMaxLoc(pre.gray, &lo, &hi);
    if (hi - lo >= 8.0)
        pre.otsu_threshold = cv::threshold(pre.gray, pre.otsu, 0, 255, cv::THRESH_BINARY | cv::THRESH_OTSU);
    else
        warn("the mosaic has no contrast (luminance " + std::to_string(static_cast<int>(lo)) + ".." +
             std::to_string(static_cast<int>(hi)) + "): no foreground");

    // The casing plane: background pixels near the casing's median level,
    // fitted by least squares (a tilted rail or camera shows as a slope).
    // Every 3rd pixel each way is plenty for three parameters.
    constexpr int kStep = 3;
    std::vector<float> bg;
    for (int y = 0; y < size.height; y += kStep) {
        const float* h = height_mm.ptr<float>(y);
        const uint8_t* v = pre.valid.ptr<uint8_t>(y);
        const uint8_t* o = pre.otsu.ptr<uint8_t>(y);
        for (int x = 0; x < size.width; x += kStep)
            if (v[x] && !o[x])
                bg.push_back(h[x]);
    }
    const double level = median_of(bg);
    // Least squares, then again on the pixels near the last fit, the band
    // narrowing to 3 mm, until the plane settles: the background also holds
    // shaded cap sides, clumps and rims, which lift the first fit by
    // millimetres. Three passes did not settle it on stereo depth (tuning
    // seed 103: the plane stayed 1.8 mm high and 2.4 mm tilted across the
    // bed, and every cap read that much low); it takes five or six.
    cv::Vec3d plane(level, 0, 0);
    double band = config.casing_band_mm;
    bool fitted = false;
    constexpr double kFinalBandMm = 3.0, kSettledMm = 0.01;
    constexpr int kMaxPasses = 12;
    for (int pass = 0; pass < kMaxPasses; ++pass) {
        double n = 0, sx = 0, sy = 0, sxx = 0, sxy = 0, syy = 0, sh = 0, sxh = 0, syh = 0;
        for (int y = 0; y < size.height; y += kStep) {
            const float* hr = height_mm.ptr<float>(y);
            const uint8_t* v = pre.valid.ptr<uint8_t>(y);
            const uint8_t* o = pre.otsu.ptr<uint8_t>(y);
            const double row_level = plane[0] + plane[2] * y;
            for (int x = 0; x < size.width; x += kStep) {
                const double h = hr[x];
                if (!v[x] || o[x] || std::abs(h - (row_level + plane[1] * x)) > band)
                    continue;
                n += 1;
                sx += x;
                sy += y;
                sxx += double(x) * x;
                sxy += double(x) * y;
                syy += double(y) * y;
                sh += h;
                sxh += x * h;
                syh += y * h;
            }
        }
        const cv::Matx33d ata(n, sx, sy, sx, sxx, sxy, sy, sxy, syy);
        if (n < 50 || cv::determinant(ata) <= 1e-9)
            break;
        const cv::Vec3d last = plane;
        cv::solve(ata, cv::Vec3d(sh, sxh, syh), plane, cv::DECOMP_CHOLESKY);
        pre.casing_samples = static_cast<int>(n);
        fitted = true;
        // The largest change of the plane over the mosaic's corners.
        double moved = 0;
        for (const double cx : {0.0, static_cast<double>(size.width)})
            for (const double cy : {0.0, static_cast<double>(size.height)})
                moved = std::max(moved, std::abs((plane - last).dot(cv::Vec3d(1.0, cx, cy))));
        if (band <= kFinalBandMm && moved < kSettledMm)
            break;
        band = std::max(kFinalBandMm, band / 2.5);
    }
    if (fitted) {
        pre.casing_plane = plane;
    } else if (valid_px > 0) {
        pre.casing_plane = cv::Vec3d(level, 0, 0);
        warn("too little casing is visible to fit its plane; heights are taken above the median background");
    }

    // Heights above the plane. Background pixels take the plane's level (the
    // paper's homogenisation); unknown pixels inside the foreground take the
    // mean of known neighbours within 2 px, and stay 0 where none are near.
    const cv::Vec3d p = pre.casing_plane;
    for (int y = 0; y < size.height; ++y) {
        const float* h = height_mm.ptr<float>(y);
        const uint8_t* v = pre.valid.ptr<uint8_t>(y);
        float* out = pre.height.ptr<float>(y);
        const double row_level = p[0] + p[2] * y;
        for (int x = 0; x < size.width; ++x)
            if (v[x])
                out[x] = static_cast<float>(h[x] - (row_level + p[1] * x));
    }
    for (int y = 0; y < size.height; ++y)
        for (int x = 0; x < size.width; ++x) {
            if (pre.valid(y, x) || !pre.otsu(y, x))
                continue;
            double sum = 0;
            int count = 0;
            for (int dy = -2; dy <= 2; ++dy)
                for (int dx = -2; dx <= 2; ++dx) {
                    const int qx = x + dx, qy = y + dy;
                    if (qx >= 0 && qy >= 0 && qx < size.width && qy < size.height && pre.valid(qy, qx)) {
                        sum += pre.height(qy, qx);
                        ++count;
                    }
                }
            if (count)
                pre.height(y, x) = static_cast<float>(sum / count);
        }

    // Luminance of the casing and of what stands tall, for our colour test.
    std::vector<float> casing_gray, tall_gray;
    for (int y = 0; y < size.height; y += kStep)
        for (int x = 0; x < size.width; x += kStep) {
            if (!pre.valid(y, x))
                continue;
            const float h = pre.height(y, x);
            if (std::abs(h) < 2.0f)
                casing_gray.push_back(pre.gray(y, x));
            else if (h > 8.0f && h < 200.0f)
                tall_gray.push_back(pre.gray(y, x));
        }
    pre.casing_gray = casing_gray.empty() ? pre.otsu_threshold : median_of(casing_gray);
    pre.cap_gray = tall_gray.empty() ? 255.0 : median_of(tall_gray);
    return pre;
}


Segmentation segment(const cv::Mat& rgb, const cv::Mat& height_mm, const Raster& raster, const SegmentConfig& config,
                     const StageHook& hook) {
    check_inputs(rgb, height_mm);
    Segmentation out;
    const double mm_per_px = std::sqrt(raster.mm_per_px_x * raster.mm_per_px_y);
    if (rgb.empty() || !(mm_per_px > 0)) {
        out.labels = cv::Mat1i::zeros(rgb.size());
        out.warnings.push_back("empty mosaic: nothing to segment");
        return out;
    }
    const int min_side_px = static_cast<int>(std::ceil(std::sqrt(config.min_cap_area_mm2) / mm_per_px));
    if (rgb.cols < min_side_px || rgb.rows < min_side_px) {
        out.labels = cv::Mat1i::zeros(rgb.size());
        out.warnings.push_back("mosaic of " + std::to_string(rgb.cols) + "x" + std::to_string(rgb.rows) +
                               " px is smaller than the smallest cap: nothing to segment");
        return out;
    }
    if (mm_per_px > kFinestNeededMmPerPx) {
        char text[200];
        std::snprintf(text, sizeof text,
                      "mosaic at %.1f mm/px is coarse for segmentation: a 10 mm cap spans %.0f px and a bin rim "
                      "%.0f; expect merged and missed caps above %.0f mm/px",
                      mm_per_px, 10.0 / mm_per_px, 10.0 / mm_per_px, kFinestNeededMmPerPx);
        out.warnings.push_back(text);
    }
    const Preprocessed pre = preprocess(rgb, height_mm, config, &out.warnings);
    if (hook)
        hook("preprocess");
    if (config.method == SegmentMethod::RdGuideNet) {
        out.labels = segment_rd_guidenet(pre, mm_per_px, config, hook, out);
        out.caps = measure_caps(out.labels, pre.height, raster);
        if (hook)
            hook("measure");
    } else {
        out.labels = segment_watershed(pre, raster, mm_per_px, config, hook, out); // measures as it validates
    }
    return out;
}

} // namespace capwatch::pipeline
