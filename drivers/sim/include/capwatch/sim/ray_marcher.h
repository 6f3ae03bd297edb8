#pragma once
// A second renderer of the simulated bed that shares no code with the
// rasterizer: every pixel's ray is marched through the bed's height field
// (BedModel::ground_height and each CapState::height_at, the same
// functions the ground truth is drawn from) until it meets the surface.
// The rasterizer draws meshes (caps with a rolled skirt under the rim,
// tessellated casing); this draws the height field itself, with its own
// camera, shading and depth-artefact model. It exists to cross-check the
// rasterizer, and through it the stitcher's geometry: a stitcher tuned to
// one renderer's conventions (pixel centres, the rig's rotation, what a
// cap's side looks like) fails on the other's frames.
//
// Depth artefacts, its own: Z^2 noise correlated over a few pixels, and no
// depth where the second camera (one baseline along +x) cannot see the
// point (a shadow ray marched from it), as stereo has none there.

#include "capwatch/sim/bed_model.h"
#include "capwatch/sim/renderer.h"

#include <opencv2/core.hpp>

#include <cstdint>
#include <vector>

namespace capwatch::sim {

class RayMarcher {
public:
    // The caps of `state` are copied into the marcher's cells: it is built
    // once a scan.
    RayMarcher(const BedModel& model, const BedState& state);

    // The frame the camera takes from `camera_pos_mm` (its true optical
    // centre over the bed), the rig as the scenario has it. rgb, depth,
    // true_z and surface (surface_code(): casing, rim, floor, or the cap's
    // top or side, the wall below its rim, with its id) are filled.
    // Thread-safe.
    RenderedFrame render(const SimCamera& camera, cv::Point2d camera_pos_mm, uint64_t frame_seed) const;

    // The surface height at bed (x, y), and the cap there (its id, 0: none).
    double height(double x, double y, int* cap_id = nullptr) const;

    // Where the ray from `eye` (bed mm, height above the casing) along
    // `dir` (any length, pointing down) first meets the surface: the ray
    // parameter, +inf for none within reach.
    double march(const cv::Vec3d& eye, const cv::Vec3d& dir) const;

private:
    bool cell_at(double x, double y, int& col, int& row) const; // false: outside the grid
    double bound_at(double x, double y) const; // no surface within a cell's reach stands higher

    const BedModel& m_model;
    double m_cell_mm = 4.0;
    double m_x0 = 0, m_y0 = 0;
    int m_cols = 0, m_rows = 0;
    std::vector<std::vector<CapState>> m_caps_in_cell; // the caps that may reach each cell
    cv::Mat1f m_bound;                            // per cell: the highest surface within one cell of it
    std::vector<cv::Vec3f> m_albedo_of_id;
    std::vector<double> m_edge_of_id;
};

} // namespace capwatch::sim
