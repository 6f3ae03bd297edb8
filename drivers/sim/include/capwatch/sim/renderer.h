#pragma once
// The simulated ZED Mini: renders the bed from any rail position as the
// rectified left camera sees it, with stereo-like depth.
//
// Depth artefacts follow how a stereo camera fails, not a generic noise:
// error grows with Z^2 and is spatially correlated (block matching), the
// foreground fattens into the background at depth edges, background strips
// beside tall caps that the right camera cannot see have no depth, and so do
// the left columns that have no match and some textureless or specular spots.

#include "capwatch/sim/bed_model.h"
#include "capwatch/sim/rasterizer.h"

#include <opencv2/core.hpp>

#include <cstdint>
#include <vector>

namespace capwatch::sim {

struct SimCamera {
    int width = 1280, height = 720;
    double fx = 693.0, fy = 693.0, cx = 639.5, cy = 359.5;
    double height_mm = 749.0;     // optical centre above the casing
    double baseline_mm = 63.0;    // ZED Mini
    double depth_unit_mm = 0.1;   // of the uint16 depth image
    double disparity_sigma_px = 0.1;
};

struct RenderedFrame {
    cv::Mat rgb;         // CV_8UC3 BGR
    cv::Mat depth;       // CV_16UC1 in depth_unit_mm, 0 = no depth
    cv::Mat1f true_z;    // noise-free depth of the visible surface, mm
    cv::Mat1i surface;   // surface_code per pixel
};

// Per-scan rendering state: the cap meshes of one bed state and the light.
struct SimScene {
    int scan_index = 0;
    std::vector<Mesh> caps;
    std::vector<cv::Vec3f> cap_albedo; // by cap id
    float light_gain = 1.0f;
    cv::Vec3f light_tint{1, 1, 1};
};

class BedRenderer {
public:
    BedRenderer(const BedModel& model, const SimCamera& camera);

    SimScene prepare(const BedState& state, int scan_index) const;
    // Thread-safe: frames of one scene may be rendered in parallel.
    RenderedFrame render(const SimScene& scene, cv::Point2d camera_pos_mm, uint64_t frame_seed) const;

    const SimCamera& camera() const { return m_camera; } // as it really is

private:
    void build_static_meshes();
    cv::Vec3f shade(const SimScene& scene, int32_t surface, const cv::Vec3f& world, const cv::Vec3f& normal,
                    const cv::Point3d& eye) const;
    void add_depth_artefacts(RenderedFrame& frame, uint64_t seed) const;

    const BedModel& m_model;
    SimCamera m_camera;           // the true camera: the rig's height error applied
    cv::Matx33d m_rotation;       // the rig's roll, pitch and yaw
    std::vector<Mesh> m_static; // casing, rims, floor
};

// Mesh of one cap: the dome over its elliptical outline, and a skirt from
// the rim down to the casing (the side and underside seen off-axis).
Mesh cap_mesh(const CapState& cap);

} // namespace capwatch::sim
