#pragma once
// Frames of a flat, textured casing plane seen by a small pinhole camera:
// exact geometry with no simulator, fast enough for emulated test runs.

#include "capwatch/pipeline/stitch.h"

#include <cmath>
#include <vector>

namespace capwatch::testing {

inline pipeline::PinholeCamera small_camera() {
    pipeline::PinholeCamera c;
    c.width = 320;
    c.height = 180;
    c.fx = c.fy = 173.25; // the ZED's 693 px scaled by 1/4: same field of view
    c.cx = 159.5;
    c.cy = 89.5;
    return c;
}

// Texture of the plane at bed (x, y): a few incommensurate waves, no
// repetition within the search ranges.
inline double plane_texture(double x, double y) {
    return 128.0 + 30.0 * std::sin(x / 23.0 + 0.3) * std::cos(y / 31.0) + 25.0 * std::sin((x + 2.1 * y) / 13.7) +
           20.0 * std::cos((1.7 * x - y) / 9.3) + 15.0 * std::sin(x / 5.9 + y / 7.3);
}

struct PlaneScan {
    std::vector<pipeline::Frame> frames;
    std::vector<cv::Point2d> true_camera_mm;
};

// Frames at rail positions 0, spacing, ...; `error_mm(i)` is where camera i
// really is relative to the reported position.
template <class Error>
PlaneScan plane_scan(const pipeline::PinholeCamera& cam, int count, double spacing_mm, Error error_mm) {
    PlaneScan s;
    for (int i = 0; i < count; ++i) {
        const double rail = i * spacing_mm;
        const cv::Point2d pos = cv::Point2d(0.0, rail) + error_mm(i);
        pipeline::Frame f;
        f.rail_mm = rail;
        f.rgb.create(cam.height, cam.width, CV_8UC3);
        f.depth.create(cam.height, cam.width, CV_16UC1);
        const double z = cam.height_mm;
        for (int v = 0; v < cam.height; ++v)
            for (int u = 0; u < cam.width; ++u) {
                const double x = pos.x + (u - cam.cx) * z / cam.fx, y = pos.y + (v - cam.cy) * z / cam.fy;
                const auto g = cv::saturate_cast<uint8_t>(plane_texture(x, y));
                f.rgb.at<cv::Vec3b>(v, u) = cv::Vec3b(g, g, g);
                f.depth.at<uint16_t>(v, u) = static_cast<uint16_t>(std::lround(z / cam.depth_unit_mm));
            }
        s.frames.push_back(f);
        s.true_camera_mm.push_back(pos);
    }
    return s;
}

inline pipeline::StitchConfig small_stitch_config() {
    pipeline::StitchConfig c;
    c.strip_px = 25;    // the paper's 100 px at a quarter of the resolution
    c.mm_per_px = 4.0;  // near the small camera's 4.3 mm per pixel
    c.edge_guard_px = 1;
    c.match_sigma_mm = 0.4; // a match is good to ~0.1 px, and these pixels are 4.3 mm
    return c;
}

} // namespace capwatch::testing
