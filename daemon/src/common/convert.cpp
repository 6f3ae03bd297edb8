#include "capwatch/daemon/common/convert.h"

namespace capwatch::app {

pipeline::PinholeCamera to_pipeline(const storage::CameraInfo& c) {
    pipeline::PinholeCamera p;
    p.width = c.width;
    p.height = c.height;
    p.fx = c.fx;
    p.fy = c.fy;
    p.cx = c.cx;
    p.cy = c.cy;
    p.depth_unit_mm = c.depth_unit_mm;
    p.height_mm = c.height_mm;
    return p;
}

pipeline::BedRegion to_pipeline(const storage::BedInfo& b) {
    return {b.x_min_mm, b.x_max_mm, b.y_min_mm, b.y_max_mm};
}

pipeline::StitchConfig to_pipeline(const StitchSettings& s) {
    pipeline::StitchConfig c;
    c.method = s.method == "row-append" ? pipeline::StitchMethod::RowAppend : pipeline::StitchMethod::Orthographic;
    c.strip_px = s.strip_px;
    c.search_x_mm = s.search_x_mm;
    c.search_y_mm = s.search_y_mm;
    c.match_strip_mm = s.match_strip_mm;
    c.match_max_height_mm = s.match_max_height_mm;
    c.match_half_width_mm = s.match_half_width_mm;
    c.min_score = s.min_score;
    c.mm_per_px = s.mm_per_px;
    c.average_reach_mm = s.average_reach_mm;
    c.rail_sigma_mm = s.rail_sigma_mm;
    c.match_sigma_mm = s.match_sigma_mm;
    c.self_calibrate = s.self_calibrate;
    c.height_sigma_mm = s.height_sigma_mm;
    c.depth_scale_sigma = s.depth_scale_sigma;
    c.rail_scale_sigma = s.rail_scale_sigma;
    c.solve_rail_scale = s.solve_rail_scale;
    c.solve_yaw = s.solve_yaw;
    c.bin_width_mm = s.bin_width_mm;
    c.bin_width_sigma_mm = s.bin_width_sigma_mm;
    c.rail_scale_min_error = s.rail_scale_min_error;
    c.rail_scale_carry_sigma = s.rail_scale_carry_sigma;
    c.drift_sigma_mm_per_m = s.drift_sigma_mm_per_m;
    c.drift_carry_sigma_mm_per_m = s.drift_carry_sigma_mm_per_m;
    return c;
}

pipeline::SegmentConfig to_pipeline(const SegmentSettings& s, const std::string& depth_engine) {
    pipeline::SegmentConfig c;
    c.method = s.method == "rd-guidenet" ? pipeline::SegmentMethod::RdGuideNet : pipeline::SegmentMethod::Watershed;
    c.max_cap_diameter_mm = s.max_cap_diameter_mm;
    c.min_cap_area_mm2 = s.min_cap_area_mm2;
    c.min_cap_edge_mm = s.min_cap_edge_mm;
    c.cap_colour_share = s.cap_colour_share;
    c.min_dynamic_mm = s.min_dynamic_mm;
    c.split_min_dynamic_mm = s.split_min_dynamic_mm;
    c.reclaim_grow_mm = s.reclaim_grow_mm;
    c.max_unmeasured_share = s.max_unmeasured_share;
    c.far_side_loss_share = depth_engine == "stereo" ? s.far_side_loss_share_stereo : s.far_side_loss_share_synthetic;
    c.cap_top_smooth_mm = s.cap_top_smooth_mm;
    c.shading_max_shift_mm = s.shading_max_shift_mm;
    c.shading_min_cap_area_mm2 = s.shading_min_cap_area_mm2;
    c.shading_min_caps = s.shading_min_caps;
    c.smooth_sigma_mm = s.smooth_sigma_mm;
    c.edge_distance_weight = s.edge_distance_weight;
    c.structure_run_mm = s.structure_run_mm;
    c.min_marker_separation_mm = s.min_marker_separation_mm;
    return c;
}

storage::RasterInfo to_storage(const pipeline::Raster& r) { return {r.x0_mm, r.y0_mm, r.mm_per_px_x, r.mm_per_px_y}; }

storage::CaptureInfo capture_info(const Config& config, const std::string& description) {
    storage::CaptureInfo info;
    info.description = description;
    const CameraConfig& c = config.camera;
    info.camera = {c.width, c.height, c.fx, c.fy, c.cx, c.cy, c.depth_unit_mm, c.height_mm};
    info.bed = {config.bed.x_min_mm, config.bed.x_max_mm, config.bed.y_min_mm, config.bed.y_max_mm};
    return info;
}

sim::SimCamera to_sim(const CameraConfig& c) {
    sim::SimCamera s;
    s.width = c.width;
    s.height = c.height;
    s.fx = c.fx;
    s.fy = c.fy;
    s.cx = c.cx;
    s.cy = c.cy;
    s.height_mm = c.height_mm;
    s.baseline_mm = c.baseline_mm;
    s.depth_unit_mm = c.depth_unit_mm;
    return s;
}

sim::BedScenario scenario_of(const SimulatorConfig& simulator) {
    sim::BedScenario s = sim::scenario_preset(simulator.scenario);
    s.seed = static_cast<uint64_t>(simulator.seed);
    s.start_h = simulator.start_h;
    s.cap_height_scale = simulator.cap_height_scale;
    const SimRigConfig& r = simulator.rig;
    s.rig.height_error_mm = r.height_error_mm;
    s.rig.roll_deg = r.roll_deg;
    s.rig.pitch_deg = r.pitch_deg;
    s.rig.yaw_deg = r.yaw_deg;
    if (r.drift_mm_per_m)
        s.rail_x_drift_mm_per_m = *r.drift_mm_per_m;
    s.rig.rail_scale_error = r.rail_scale_error;
    s.rig.depth_scale_error = r.depth_scale_error;
    s.rig.depth_offset_mm = r.depth_offset_mm;
    return s;
}

std::vector<pipeline::Frame> to_pipeline_frames(const storage::ScanInfo& scan,
                                                std::vector<storage::FrameImages>&& images) {
    std::vector<pipeline::Frame> frames;
    frames.reserve(images.size());
    for (size_t i = 0; i < images.size(); ++i)
        frames.push_back({std::move(images[i].rgb), std::move(images[i].depth), scan.frames[i].rail_mm});
    return frames;
}

drivers::RailOptions to_drivers(const RailConfig& r) {
    drivers::RailOptions o;
    o.port = r.port;
    o.baud = r.baud;
    o.axis = r.axis.at(0);
    o.travel_mm = r.travel_mm;
    o.feed_mm_per_min = r.feed_mm_per_min;
    o.accel_mm_per_s2 = r.accel_mm_per_s2;
    o.steps_per_mm = r.steps_per_mm;
    o.homing = r.homing;
    o.home_at_max = r.home_at_max;
    o.allow_unlock = r.allow_unlock;
    o.write_settings = r.write_settings;
    o.position_tolerance_mm = r.position_tolerance_mm;
    o.park_mm = r.park_mm;
    o.banner_timeout_s = r.banner_timeout_s;
    o.reply_timeout_s = r.reply_timeout_s;
    o.homing_timeout_s = r.homing_timeout_s;
    o.sim_speedup = r.sim_speedup;
    o.sim_garbage_every_n_lines = r.sim_garbage_every_n_lines;
    o.sim_alarm_on_move = r.sim_alarm_on_move;
    o.usb_id = r.usb_id;
    return o;
}

drivers::LightOptions to_drivers(const LightConfig& l) {
    drivers::LightOptions o;
    o.line.chip = l.chip;
    o.line.line = l.line;
    o.line.active_low = l.active_low;
    o.warmup_s = l.warmup_s;
    return o;
}

drivers::CameraOptions to_drivers(const CameraConfig& c) {
    drivers::CameraOptions o;
    o.device = c.device;
    o.calibration_file = c.calibration_file;
    o.serial = c.serial;
    o.width = c.width;
    o.height = c.height;
    o.fps = c.fps;
    o.exposure = c.exposure;
    o.gain = c.gain;
    o.stereo.min_depth_mm = c.min_depth_mm;
    o.stereo.max_depth_mm = c.max_depth_mm;
    o.stereo.casing_distance_mm = c.height_mm;
    o.stereo.specular_fill_radius_mm = c.specular_fill_radius_mm;
    o.stereo.min_texture_dn = c.min_texture_dn;
    o.max_failures = c.max_failures;
    o.depth_unit_mm = c.depth_unit_mm;
    return o;
}

} // namespace capwatch::app
