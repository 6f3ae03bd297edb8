#pragma once
// Stitching the frames of one scan into a bed mosaic.
//
// Two methods, chosen by StitchConfig::method:
//
//  * RowAppend, the paper's: a 100 px strip from the bottom of frame i is
//    found in frame i+1 by cv::matchTemplate (TM_CCOEFF_NORMED) in a band
//    predicted from the rail positions, and frame i+1's new bottom rows are
//    appended. Each bed row then comes from 300+ mm off-axis, so tall caps
//    appear displaced by parallax (a 40 mm cap ~19 mm) and their sides show.
//
//  * Orthographic (default): every frame pixel is back-projected with its own
//    depth into bed coordinates, so the strips are matched in a view where
//    casing and caps move alike (no parallax bias in the offsets), the frame
//    positions are solved from the matches and the reported rail positions
//    together, and each bed point is taken from the frame that sees it
//    closest to nadir. The result is the bed seen straight from above.
//
// Errors: a contract violation (frames of different sizes, wrong pixel types)
// throws std::invalid_argument; degenerate data (no texture, no depth) is not
// an error: the stitcher falls back and says so in `warnings`.

#include "capwatch/pipeline/geometry.h"

#include <opencv2/core.hpp>

#include <cstdint>
#include <span>
#include <string>
#include <vector>

namespace capwatch::pipeline {

struct Frame {
    cv::Mat rgb;           // CV_8UC3, BGR
    cv::Mat depth;         // CV_16UC1; value * depth_unit_mm = Z in mm; 0 = unknown
    double rail_mm = 0.0;  // position the rail controller reported
};

enum class StitchMethod { Orthographic, RowAppend };

struct StitchConfig {
    StitchMethod method = StitchMethod::Orthographic;
    int strip_px = 100;            // row-append (the paper's) template strip height, frame px
    double search_x_mm = 4.0;      // match search half-width across the rail
    double search_y_mm = 6.0;      // ... and along it, around the rail-predicted offset
                                   //   (a GRBL rail errs by tenths of a mm; a lost step
                                   //   or more ends on the search edge and falls back)
    double match_half_width_mm = 400.0; // strips are matched over this much bed either side
                                   //   of the rail (clipped to the bed region)
    double min_score = 0.5;        // TM_CCOEFF_NORMED below this: use the rail's offset
    int match_cell_px = 1;         // strips are matched on cells of this many frame pixels. 2 is a
                                   //   quarter of the correlation work but, measured, doubles the
                                   //   offset error (p99 0.47 -> 0.8 px); the splat costs most anyway
    double match_strip_mm = 70.0;  // orthographic strips are this long along the rail (at the
                                   //   casing). Measured: 108 mm (100 px) matched no better, a
                                   //   third slower
    double match_max_height_mm = 8.0; // strips are matched on the casing: cells higher or lower
                                   //   than this, or within 2 cells of a step this high, are left out
    double mm_per_px = 1.0;        // mosaic resolution (orthographic method)
    double rail_sigma_mm = 0.3;    // expected error of one reported rail position
    double match_sigma_mm = 0.1;   // expected error of one strip match
    double min_height_mm = -400.0; // surface heights outside this range are depth
    double max_height_mm = 160.0;  //   errors and are ignored
    double wall_footprint = 0.35;  // a pixel whose bed footprint is under this share of a
                                   //   flat pixel's sees a wall (a cap's side), not a top
    int edge_guard_px = 3;         // stereo block matching spreads a nearer surface's depth this
    double edge_step_mm = 10.0;    //   far into a farther one: such pixels (this much farther
                                   //   than a neighbour) are not trusted
    double average_reach_mm = 65.0; // heights average the frames whose centre is this near
                                    //   (at least the neighbours'; 90 averages three frames:
                                    //   dense bed caps 93.9 -> 94.9 % within 3 mm, +10 % time)
    double fill_reach_mm = 12.0;   // unknown heights beside known ones are filled from the lower
                                   //   neighbours (occlusion and edge holes are the background);
                                   //   0 disables
    // The rig solve (orthographic method): the camera's roll and pitch from
    // the casing plane, the depth scale, the rail's scale and the carriage's
    // drift from the overlaps, weighed against how far each can be off.
    bool self_calibrate = true;
    double height_sigma_mm = 2.0;        // error of the reported camera height (taped to the casing)
    double depth_scale_sigma = 0.01;     // scale error of the stereo depth
    double rail_scale_sigma = 0.005;     // error of the rail's steps/mm
    bool solve_rail_scale = true;        // follow the matched steps' scale along the rail. Off: the
                                         //   stops stay anchored on the reported positions, as without
                                         //   the solve
    double rail_scale_carry_sigma = 0.0002; // ... given the previous scan's reading (carried as the drift is)
    double rail_scale_min_error = 0.001; // ... but a scale within this of the reported one is the
                                         //   matched steps' own bias (0.03-0.06 % short on tuning
                                         //   seeds 101-103), and the reported rail is kept
    double bin_width_mm = 0.0;           // the bins' outer width across the rail, rim to rim, measured
                                         //   at install: pins the scale, which the height, depth and rail
                                         //   cannot split among themselves (0: not known)
    double bin_width_sigma_mm = 0.5;     // ... how well it is known
    bool solve_yaw = true;               // the camera's yaw from the bins' long rims (off, or no rims
                                         //   in view: the last scan's yaw, else none)
    double drift_sigma_mm_per_m = 10.0;  // the carriage's drift across the bed, per metre of rail
    double drift_carry_sigma_mm_per_m = 0.5; // ... given the previous scan's: one scan's estimate
                                         //   scatters by ~1.2 mm/m (tuning seed 106), the drift not
};

// What the rig solve found. Scale has three references that can each be off
// (the depth, the reported height, the rail) and only two measurements (the
// casing's depth, the matched steps against the rail's): the depth scale is
// the most likely split given the sigmas above, and given the bins' width
// where it is known (a third measurement, which breaks the tie). Yaw and
// drift look alike from the frames; the solve takes all of it as drift.
struct RigSolve {
    bool solved = false;            // false: the rig as reported (turned off, or too little casing)
    bool carried = false;           // the casing plane was off: the previous scan's tilt and scale
    double roll_deg = 0.0;          // about the rail's axis
    double pitch_deg = 0.0;         // about the cross-bed axis
    double yaw_deg = 0.0;           // about the optical axis, from the bins' rims (fit_yaw_from_rims)
    double yaw_sd_deg = 0.0;        // its standard error, from the rim lines' scatter (0: not read this scan)
    int rim_lines = 0;              // rim lines the yaw came from (0: carried from the last scan, or none)
    double casing_distance_mm = 0.0;// optical centre to the casing plane, as the depth reads it
    double height_mm = 0.0;         // ... in true mm: the camera's height, solved
    double depth_scale = 1.0;       // reported depth / true depth
    double rail_scale = 1.0;        // true travel / reported travel (1: not solved, solve_rail_scale)
    double rail_scale_read = 0.0;   // ... as read, carried scan to scan, followed or not (0: not read)
    double drift_mm_per_m = 0.0;    // camera x per metre of rail
    double bin_width_mm = 0.0;      // the bins' width across the rail at the solved scale (0: not read)
    double bin_width_sd_mm = 0.0;   // ... its standard error: the frames' scatter and the pixel's quantum
    double bin_width_residual_mm = 0.0; // ... minus stitch.bin_width_mm (0: that not known)
    double plane_rms_mm = 0.0;      // the casing samples about their plane
    int plane_samples = 0;
    double step_rms_mm = 0.0;       // matched steps about the solved positions (RMS of x and y)
    int pairs_used = 0;
    std::string note;               // why it was not solved, or carried
};

// Bounds on a scan's rig solve. The rig barely changes between scans, so
// a solve far from the previous scan's, or one with large residuals, says
// that the geometry of this mosaic is not to be trusted (a knocked camera,
// a bed the plane fit misread, matches that slipped).
struct RigGate {
    double max_plane_rms_mm = 2.5;       // the casing about its plane (casing relief ~1.4 mm)
    double max_step_rms_mm = 0.3;        // matched steps about the positions (measured 0.02-0.04)
    double max_tilt_change_deg = 0.15;   // roll or pitch against the previous scan's (~2 mm at the casing)
    double max_yaw_change_deg = 0.1;     // ... the yaw (~1.7 mm at the far end of a 1 m rail)
    double max_depth_scale_change = 0.002;
    double max_drift_change_mm_per_m = 3.0; // one scan's drift is noisy: 0.2-2.0 mm/m on tuning seeds 102, 105
    double max_bin_width_residual_mm = 1.5; // the solved width against the known one: the reported height and
                                            //   the width disagree (~6 mm of height, or the wrong width set)
};

// Empty when this scan's solve is within the gate (and near `previous`,
// when given and solved); otherwise what is out of bounds, for people.
std::string rig_concern(const RigSolve& rig, const RigSolve* previous, const RigGate& gate = {});

struct PairOffset {
    cv::Point2d offset_px;     // displacement of frame i+1 from frame i, px at the casing plane
    cv::Point2d predicted_px;  // the same from the reported rail positions
    double score = 0.0;        // TM_CCOEFF_NORMED at the peak
    bool fell_back = false;    // score too low or peak at the search edge: predicted used
    bool second_opinion = false; // the first match lay far from what the other pairs say; the frames'
                                 //   edge strips, nearer them, gave this one (also for a low score)
    bool left_out = false;     // ... and they did not either: not used
    std::string reason;        // why it fell back
};

struct Mosaic {
    StitchMethod method = StitchMethod::Orthographic;
    cv::Mat rgb;        // CV_8UC3 on `raster`
    cv::Mat height_mm;  // CV_32FC1 surface height above the casing; NaN = unknown
    cv::Mat filled;     // CV_8UC1, 255 where the height was filled in from neighbours, not measured
    Raster raster;
    std::vector<PairOffset> pairs;        // frames.size() - 1 entries
    std::vector<cv::Point2d> camera_mm;   // estimated optical-centre position per frame, bed mm
    RigSolve rig;
    std::vector<std::string> warnings;
};

// Stitches one scan's frames (in rail order) and crops to `region`.
// `previous`: the last scan's rig solve; where this scan's casing plane is
// implausible or outside the gate against it, its tilt and scale are used
// (RigSolve::carried).
Mosaic stitch(std::span<const Frame> frames, const PinholeCamera& camera, const BedRegion& region,
              const StitchConfig& config, const RigSolve* previous = nullptr);

// Depth image of a mosaic (Z = height_mm of the camera - surface height) in
// the camera's depth units, 0 where unknown: the contract's mosaic.depth.png.
cv::Mat mosaic_depth_image(const Mosaic& mosaic, const PinholeCamera& camera);

// --- stages, exposed for tests and benchmarks -----------------------------

struct MatchResult {
    cv::Point2d shift_px;  // where the template's top-left corner lies in the search image
    double score = 0.0;
    bool ok = false;
    std::string reason;
};

// TM_CCOEFF_NORMED match of `templ` in `search` (same type, CV_8U or CV_32F) with
// sub-pixel refinement. Not ok when the template has no texture, the score is
// under `min_score`, or the peak sits on the edge of the search range.
MatchResult match_template(const cv::Mat& search, const cv::Mat& templ, double min_score);

// Least-squares frame positions along one axis: priors `reported[i]`
// (weight 1/rail_sigma^2) and relative measurements c[i+1]-c[i] = step[i]
// (weight 1/match_sigma^2 where `use_step[i]`).
std::vector<double> solve_positions(std::span<const double> reported, std::span<const double> step,
                                    std::span<const uint8_t> use_step, double rail_sigma_mm,
                                    double match_sigma_mm);

// The same with each axis's priors on a line through the rail's zero:
// c[i] ~ slope * reported[i] (weight 1/rail_sigma^2), with the slope itself
// ~ slope_prior (weight 1/slope_sigma^2). Across the bed the slope is the
// carriage's drift; along it, the rail's scale.
struct LineSolve {
    std::vector<double> position_mm;
    double slope = 0.0;
    double slope_sd = 0.0; // its standard error under the sigmas given
};
LineSolve solve_positions_on_line(std::span<const double> reported, std::span<const double> step,
                                  std::span<const uint8_t> use_step, double rail_sigma_mm, double match_sigma_mm,
                                  double slope_prior, double slope_sigma);

// The casing plane seen by every frame's depth, pooled: a robust fit of
// 1/Z = c . ((u - cx)/fx, (v - cy)/fy, 1), which a plane obeys exactly, to
// the farthest common surface within `band`. Its normal gives the rig's
// roll and pitch, 1/|c| the depth to the casing.
struct CasingPlane {
    bool ok = false;
    cv::Vec3d normal{0, 0, 1};  // unit, camera coordinates
    double distance_mm = 0.0;   // as the depth reads it
    double rms_mm = 0.0;
    int samples = 0;
    std::string note;
};
CasingPlane fit_casing_plane(std::span<const Frame> frames, const cv::Rect& band, const PinholeCamera& camera,
                             const StitchConfig& config);

// The rig's yaw from the bins' long rims: in each frame, the outer top edge
// of each side rim (where the floor beside the bin gives way to the rim's
// top) is a line along the bed, whose slope after `camera.tilt` (roll and
// pitch, no yaw) is the yaw. `casing_depth_mm` is the casing's reported
// depth. Not ok with fewer than 4 rim lines that agree.
struct YawFit {
    bool ok = false;
    double yaw_deg = 0.0;
    double yaw_sd_deg = 0.0;  // standard error, from the lines' scatter about themselves
    double rms_mm = 0.0;      // mean scatter of a rim's edge about its line
    int lines_used = 0;
    std::string note;
};
YawFit fit_yaw_from_rims(std::span<const Frame> frames, const PinholeCamera& camera, double casing_depth_mm);

// The bins' outer width across the rail, from every frame that sees both
// side rims: each row's outer top edges, found in the depth and placed to a
// fraction of a pixel in the image, set on the bed at the rim top's depth
// through `camera` (its tilt and depth scale). The one length that pins the
// rig's scale. Not ok with fewer than 3 frames of 20 such rows.
struct BinWidthFit {
    bool ok = false;
    double width_mm = 0.0;  // median of the frames' medians
    double sd_mm = 0.0;     // its standard error
    int frames_used = 0, rows = 0;
    std::string note;
};
BinWidthFit measure_bin_width(std::span<const Frame> frames, const PinholeCamera& camera, double casing_depth_mm);

// Whether the depth at frame pixel (u, v) is likely foreground fattening:
// the pixel lies on the near side of a depth step (within `guard_px` of a
// pixel more than `step` depth units farther) and its gray value is nearer
// the far side's than that of the near surface `guard_px + 1` inside.
bool is_fattened_depth(const cv::Mat& depth, const cv::Mat1b& gray, int u, int v, int guard_px, int step);

} // namespace capwatch::pipeline
