#include "capwatch/daemon/common/stitch_report.h"

#include <algorithm>
#include <cmath>

namespace capwatch::app {

HeightCoverage height_coverage(const pipeline::Mosaic& mosaic) {
    long measured = 0, filled = 0, unknown = 0;
    for (int r = 0; r < mosaic.height_mm.rows; ++r)
        for (int c = 0; c < mosaic.height_mm.cols; ++c) {
            if (std::isnan(mosaic.height_mm.at<float>(r, c)))
                ++unknown;
            else if (!mosaic.filled.empty() && mosaic.filled.at<uint8_t>(r, c))
                ++filled;
            else
                ++measured;
        }
    const double cells = std::max(1.0, double(measured + filled + unknown));
    return {measured / cells, filled / cells, unknown / cells};
}

nlohmann::ordered_json rig_json(const pipeline::RigSolve& rig) {
    nlohmann::ordered_json j = {{"solved", rig.solved}};
    if (!rig.solved) {
        j["note"] = rig.note;
        return j;
    }
    j["carried"] = rig.carried;
    if (!rig.note.empty())
        j["note"] = rig.note;
    j["roll_deg"] = rig.roll_deg;
    j["pitch_deg"] = rig.pitch_deg;
    j["yaw_deg"] = rig.yaw_deg;
    j["yaw_sd_deg"] = rig.yaw_sd_deg;
    j["rim_lines"] = rig.rim_lines;
    j["casing_distance_mm"] = rig.casing_distance_mm;
    j["height_mm"] = rig.height_mm;
    j["depth_scale"] = rig.depth_scale;
    j["rail_scale"] = rig.rail_scale;
    if (rig.rail_scale_read > 0.0)
        j["rail_scale_read"] = rig.rail_scale_read;
    j["drift_mm_per_m"] = rig.drift_mm_per_m;
    if (rig.bin_width_mm > 0.0) {
        j["bin_width_mm"] = rig.bin_width_mm;
        j["bin_width_sd_mm"] = rig.bin_width_sd_mm;
        j["bin_width_residual_mm"] = rig.bin_width_residual_mm;
    }
    j["residuals"] = {{"plane_rms_mm", rig.plane_rms_mm},
                      {"plane_samples", rig.plane_samples},
                      {"step_rms_mm", rig.step_rms_mm},
                      {"pairs_used", rig.pairs_used}};
    return j;
}

nlohmann::ordered_json stitch_report(const pipeline::Mosaic& mosaic, const std::string& scan_id,
                                     const std::string& method) {
    nlohmann::ordered_json j;
    j["format"] = "capwatch-stitch/1";
    j["scan_id"] = scan_id;
    j["method"] = method;
    j["raster"] = {{"x0_mm", mosaic.raster.x0_mm},
                   {"y0_mm", mosaic.raster.y0_mm},
                   {"mm_per_px_x", mosaic.raster.mm_per_px_x},
                   {"mm_per_px_y", mosaic.raster.mm_per_px_y},
                   {"width", mosaic.raster.width},
                   {"height", mosaic.raster.height}};
    j["rig"] = rig_json(mosaic.rig);
    auto& pairs = j["pairs"] = nlohmann::ordered_json::array();
    for (size_t i = 0; i < mosaic.pairs.size(); ++i) {
        const auto& p = mosaic.pairs[i];
        nlohmann::ordered_json pj = {{"frames", {i, i + 1}},
                                     {"offset_px", {p.offset_px.x, p.offset_px.y}},
                                     {"predicted_px", {p.predicted_px.x, p.predicted_px.y}},
                                     {"score", p.score},
                                     {"fell_back", p.fell_back}};
        if (p.fell_back)
            pj["reason"] = p.reason;
        if (p.second_opinion)
            pj["second_opinion"] = true;
        if (p.left_out)
            pj["left_out"] = true;
        pairs.push_back(pj);
    }
    auto& cams = j["camera_mm"] = nlohmann::ordered_json::array();
    for (const auto& c : mosaic.camera_mm)
        cams.push_back({c.x, c.y});
    const HeightCoverage cover = height_coverage(mosaic);
    j["height_coverage"] = {{"measured", cover.measured}, {"filled", cover.filled}, {"unknown", cover.unknown}};
    j["warnings"] = mosaic.warnings;
    return j;
}

} // namespace capwatch::app
