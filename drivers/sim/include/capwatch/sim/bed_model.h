#pragma once
// The simulated growing room: two bins of casing along the rail, one flush of
// white button mushrooms that pin, grow, cluster, flatten and get picked.
//
// Everything is a pure function of the scenario (seed included) and the bed
// time, so a scan can be rendered again, one frame at a time, in any order.

#include <opencv2/core.hpp>

#include <cstdint>
#include <span>
#include <string>
#include <vector>

namespace capwatch::sim {

// Scenario knobs, physical units. Defaults are the "default" preset.
struct BedScenario {
    uint64_t seed = 1;

    // Bins: rectangles of casing with plastic rims standing above it.
    int bin_count = 2;
    double bin_outer_x_mm = 571.5;     // across the rail
    double bin_outer_y_mm = 444.5;     // along the rail
    double bin_gap_mm = 60.0;          // floor between bins
    double bins_center_y_mm = 450.0;   // centre of the row of bins, bed y
    double rim_thickness_mm = 10.0;
    double rim_height_mm = 40.0;       // rim top above the casing
    double floor_below_casing_mm = 300.0; // the shelf the bins stand on

    // Casing: peat and lime, large-scale relief plus clumps.
    double casing_relief_mm = 1.8;     // amplitude of the smooth relief
    double clump_density_per_m2 = 1400.0;
    double clump_height_mm = 4.0;      // typical clump height
    double clump_radius_mm = 7.0;      // typical clump radius

    // The flush.
    int flush_caps = 560;              // caps that pin during the flush
    double pin_window_h = 44.0;        // pins appear over [0, pin_window_h]
    double cluster_share = 0.6;        // share of caps that grow in clusters
    double cluster_mean_size = 4.0;    // caps per cluster
    double pin_diameter_mm = 10.0;     // diameter when first visible
    double final_diameter_mean_mm = 48.0;
    double final_diameter_sd_mm = 7.0;
    double final_diameter_min_mm = 35.0;
    double final_diameter_max_mm = 65.0;
    double growth_rate_per_h = 0.09;   // logistic rate of the diameter
    double growth_rate_sd = 0.015;
    double cap_height_scale = 1.0;     // cap tops and stems times this (real beds: 0.8-1.4)

    // Picking sessions remove caps that reached picking size.
    bool picking = true;
    double picking_first_h = 34.0;
    double picking_interval_h = 8.0;
    double pick_diameter_mm = 40.0;

    // Imaging.
    double depth_noise_scale = 1.0;    // 1: ~1.3 mm at 0.75 m, growing with Z^2
    int depth_fattening_px = 3;        // widest foreground fattening at depth edges (0: none)
    double depth_hole_blobs = 6.0;     // textureless/specular holes per frame (mean)
    double illumination_drift = 0.06;  // scan-to-scan light level change (share)
    double image_noise_dn = 1.5;       // RGB sensor noise, 8-bit levels
    double dark_frame_share = 0.0;     // share of frames that come out black (faults)

    // Rail: where the camera really is, versus the reported position.
    double rail_sigma_mm = 0.25;       // per-stop position error along the rail
    double rail_x_drift_mm_per_m = 0.8;// carriage drift across the bed
    double rail_x_wobble_mm = 0.15;

    // The physical rig where it departs from what the capture set reports
    // (capture.yaml's camera and each frame's rail_mm): what a stitcher must
    // find out for itself. Intrinsics (fx, fy, cx, cy) are not here: the
    // camera's calibration reports them, so they vary through the camera config.
    struct Rig {
        double height_error_mm = 0;    // true optical-centre height minus the reported one
        double roll_deg = 0;           // about the rail's axis: tilts the view across the bed
        double pitch_deg = 0;          // about the cross-bed axis: tilts it along the rail
        double yaw_deg = 0;            // about the optical axis
        double rail_scale_error = 0;   // true travel / reported travel - 1 (steps/mm off)
        double depth_scale_error = 0;  // reported Z / true Z - 1
        double depth_offset_mm = 0;    // added to every reported Z
    } rig;

    // Bed time of the first scan of a capture set.
    double start_h = 26.0;
};

// "default" or "dense" (more caps, larger clusters, noisier depth).
// Throws std::invalid_argument naming the known presets otherwise.
BedScenario scenario_preset(const std::string& name);
std::vector<std::string> scenario_preset_names();

// One cap at one instant.
struct CapState {
    int id = 0;
    double x_mm = 0, y_mm = 0;   // cap centre, bed coordinates
    double diameter_mm = 0;      // equivalent-circle diameter
    double top_mm = 0;           // top of the cap above the casing
    double edge_mm = 0;          // height of the cap's rim above the casing
    double elongation = 0;       // semi-axes R(1+e) and R/(1+e): same area as the circle
    double orientation_rad = 0;
    cv::Vec3f albedo;            // BGR reflectance 0..1

    double radius_mm() const { return 0.5 * diameter_mm; }
    // Height of the cap's top surface above the casing at bed (x, y), or a
    // negative value outside the cap's outline.
    double height_at(double x, double y) const;
    // Outward surface normal at bed (x, y) inside the outline.
    cv::Vec3f normal_at(double x, double y) const;
};

struct BedState {
    double time_h = 0;
    std::vector<CapState> caps;  // every cap visible at time_h, by id
};

// Static geometry of one bin, bed mm.
struct Bin {
    double x0, x1, y0, y1;             // outer edges
    double inner_x0, inner_x1, inner_y0, inner_y1;
};

class BedModel {
public:
    explicit BedModel(const BedScenario& scenario);

    const BedScenario& scenario() const { return m_scenario; }
    const std::vector<Bin>& bins() const { return m_bins; }

    BedState state_at(double time_h) const;
    // Ids of caps picked in (from_h, to_h].
    std::vector<int> harvested_between(double from_h, double to_h) const;

    // Surface without the caps: casing, rims, floor. Heights above the casing.
    double ground_height(double x, double y) const;
    // Casing only (bilinear on the 1 mm relief grid); 0 outside the bins.
    double casing_height(double x, double y) const;
    cv::Vec3f casing_albedo(double x, double y) const;
    bool on_casing(double x, double y) const;   // inside a bin's inner area
    bool on_rim(double x, double y) const;

    // The true surface (ground and caps) straight from above, and the cap
    // whose top is highest there (0: none).
    double surface_height(const BedState& state, double x, double y, int* cap_id = nullptr) const;
    // The same over `caps` only (those that may reach (x, y): a renderer's
    // spatial index).
    double surface_height(std::span<const CapState> caps, double x, double y, int* cap_id = nullptr) const;

    // Where the optical centre really is when the rail reports `rail_mm`
    // during scan `scan_index` (bed mm).
    cv::Point2d true_camera_position(double rail_mm, int scan_index) const;

    int total_caps() const { return static_cast<int>(m_caps.size()); }

private:
    struct CapLife {
        int id;
        double x, y;
        double pin_h;          // time it becomes visible (pin diameter)
        double final_d, rate, mid_h;
        double pick_h;         // removal time; +inf if never picked
        double elongation, orientation;
        cv::Vec3f albedo;
        double diameter(double t) const;
    };
    CapState cap_state(const CapLife& cap, double t) const;
    void build_bins();
    void build_casing();
    void build_population();

    BedScenario m_scenario;
    std::vector<Bin> m_bins;
    std::vector<CapLife> m_caps;
    // Casing relief (1 mm) and albedo (0.5 mm) grids over all bins' bounding box.
    double m_grid_x0 = 0, m_grid_y0 = 0;
    cv::Mat1f m_relief;
    cv::Mat3f m_albedo;
};

} // namespace capwatch::sim
