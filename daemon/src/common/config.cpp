#include "capwatch/daemon/common/config.h"

#include "capwatch/daemon/service/http_api.h"
#include "capwatch/storage/yaml_fields.h"

#include <cctype>

namespace capwatch::app {
using storage::YamlMap;

namespace {

constexpr double kBig = 1e6;

CameraConfig parse_camera(const YamlMap& y) {
    CameraConfig c;
    c.backend = y.choice("backend", {"sim", "zed", "replay"}, std::string("sim"));
    c.device = y.string("device", "");
    c.calibration_file = y.string("calibration_file", "");
    c.replay_set = y.string("replay_set", "");
    if (c.backend == "zed" && c.device.empty())
        y.fail("device", "required when backend is zed (a V4L2 device such as /dev/video0)");
    if (c.backend == "replay" && c.replay_set.empty())
        y.fail("replay_set", "required when backend is replay (a capture set folder)");
    c.width = y.integer("width", 16, 8192, c.width);
    c.height = y.integer("height", 16, 8192, c.height);
    c.fx = y.number("fx", 1.0, 1e5, c.fx);
    c.fy = y.number("fy", 1.0, 1e5, c.fy);
    c.cx = y.number("cx", 0.0, c.width, c.cx);
    c.cy = y.number("cy", 0.0, c.height, c.cy);
    c.depth_unit_mm = y.number("depth_unit_mm", 1e-3, 10.0, c.depth_unit_mm);
    c.height_mm = y.number("height_mm", 100.0, 5000.0, c.height_mm);
    c.baseline_mm = y.number("baseline_mm", 1.0, 1000.0, c.baseline_mm);
    c.serial = y.string("serial", "");
    c.fps = y.number("fps", 1.0, 120.0, c.fps);
    c.exposure = y.integer("exposure", -1, 100000, c.exposure);
    c.gain = y.integer("gain", -1, 100000, c.gain);
    c.min_depth_mm = y.number("min_depth_mm", 100.0, 5000.0, c.min_depth_mm);
    c.max_depth_mm = y.number("max_depth_mm", c.min_depth_mm + 1.0, 10000.0, c.max_depth_mm);
    if (c.height_mm < c.min_depth_mm || c.height_mm > c.max_depth_mm)
        y.fail("max_depth_mm", "the casing (height_mm " + std::to_string(c.height_mm) +
                                   ") must lie inside [min_depth_mm, max_depth_mm]");
    c.specular_fill_radius_mm = y.number("specular_fill_radius_mm", 0.0, 200.0, c.specular_fill_radius_mm);
    c.min_texture_dn = y.number("min_texture_dn", 0.0, 50.0, c.min_texture_dn);
    c.grab_timeout_s = y.number("grab_timeout_s", 0.05, 60.0, c.grab_timeout_s);
    c.max_failures = y.integer("max_failures", 1, 100, c.max_failures);
    y.reject_unknown_keys();
    return c;
}

RailConfig parse_rail(const YamlMap& y) {
    RailConfig r;
    r.backend = y.choice("backend", {"sim", "grbl"}, std::string("sim"));
    r.port = y.string("port", "");
    if (r.backend == "grbl" && r.port.empty())
        y.fail("port", "required when backend is grbl (a tty such as /dev/ttyACM0, or auto)");
    r.baud = y.integer("baud", 1200, 2000000, r.baud);
    r.first_stop_mm = y.number("first_stop_mm", 0.0, kBig, r.first_stop_mm);
    r.stops = y.integer("stops", 1, 255, r.stops);
    r.spacing_mm = y.number("spacing_mm", 1.0, 10000.0, r.spacing_mm);
    r.travel_mm = y.number("travel_mm", 1.0, kBig, r.travel_mm);
    r.feed_mm_per_min = y.number("feed_mm_per_min", 1.0, 100000.0, r.feed_mm_per_min);
    r.settle_s = y.number("settle_s", 0.0, 60.0, r.settle_s);
    r.home_each_scan = y.boolean("home_each_scan", r.home_each_scan);
    r.usb_id = y.string("usb_id", "");
    r.axis = y.choice("axis", {"X", "Y", "Z"}, r.axis);
    r.accel_mm_per_s2 = y.number("accel_mm_per_s2", 1.0, 100000.0, r.accel_mm_per_s2);
    r.steps_per_mm = y.number("steps_per_mm", 0.01, 100000.0, r.steps_per_mm);
    r.homing = y.boolean("homing", r.homing);
    r.home_at_max = y.boolean("home_at_max", r.home_at_max);
    r.allow_unlock = y.boolean("allow_unlock", r.allow_unlock);
    r.write_settings = y.boolean("write_settings", r.write_settings);
    r.park_mm = y.number("park_mm", 0.0, r.travel_mm, r.park_mm);
    r.position_tolerance_mm = y.number("position_tolerance_mm", 0.001, 10.0, r.position_tolerance_mm);
    r.banner_timeout_s = y.number("banner_timeout_s", 0.1, 60.0, r.banner_timeout_s);
    r.reply_timeout_s = y.number("reply_timeout_s", 0.05, 60.0, r.reply_timeout_s);
    r.homing_timeout_s = y.number("homing_timeout_s", 1.0, 600.0, r.homing_timeout_s);
    r.sim_speedup = y.number("sim_speedup", 0.1, 1000.0, r.sim_speedup);
    r.sim_garbage_every_n_lines = y.integer("sim_garbage_every_n_lines", 0, 1000000, r.sim_garbage_every_n_lines);
    r.sim_alarm_on_move = y.integer("sim_alarm_on_move", 0, 1000000, r.sim_alarm_on_move);
    if (r.home_each_scan && !r.homing)
        y.fail("home_each_scan", "needs homing: true");
    if (r.stop_mm(r.stops - 1) > r.travel_mm)
        y.fail("stops", "the last stop (" + std::to_string(r.stop_mm(r.stops - 1)) + " mm) lies beyond travel_mm (" +
                            std::to_string(r.travel_mm) + " mm)");
    y.reject_unknown_keys();
    return r;
}

LightConfig parse_light(const YamlMap& y) {
    LightConfig l;
    l.backend = y.choice("backend", {"none", "gpio"}, std::string("none"));
    l.chip = y.string("chip", "");
    l.line = y.string("line", "");
    if (l.backend == "gpio" && l.chip.empty())
        y.fail("chip", "required when backend is gpio (e.g. gpiochip0)");
    if (l.backend == "gpio" && l.line.empty())
        y.fail("line", "required when backend is gpio (an offset or a line name)");
    l.active_low = y.boolean("active_low", l.active_low);
    l.warmup_s = y.number("warmup_s", 0.0, 60.0, l.warmup_s);
    y.reject_unknown_keys();
    return l;
}

SwitchConfig parse_switch(const YamlMap& y) {
    SwitchConfig w;
    w.name = y.string("name");
    w.chip = y.string("chip");
    w.line = y.string("line");
    w.active_low = y.boolean("active_low", w.active_low);
    y.reject_unknown_keys();
    return w;
}

BedConfig parse_bed(const YamlMap& y) {
    BedConfig b;
    b.x_min_mm = y.number("x_min_mm", -kBig, kBig, b.x_min_mm);
    b.x_max_mm = y.number("x_max_mm", b.x_min_mm + 1.0, kBig, b.x_max_mm);
    b.y_min_mm = y.number("y_min_mm", -kBig, kBig, b.y_min_mm);
    b.y_max_mm = y.number("y_max_mm", b.y_min_mm + 1.0, kBig, b.y_max_mm);
    y.reject_unknown_keys();
    return b;
}

StitchSettings parse_stitch(const YamlMap& y, const CameraConfig& cam) {
    StitchSettings s;
    s.method = y.choice("method", {"orthographic", "row-append"}, s.method);
    s.strip_px = y.integer("strip_px", 8, cam.height / 2, s.strip_px);
    s.search_x_mm = y.number("search_x_mm", 0.5, 200.0, s.search_x_mm);
    s.search_y_mm = y.number("search_y_mm", 0.5, 200.0, s.search_y_mm);
    s.match_strip_mm = y.number("match_strip_mm", 10.0, 300.0, s.match_strip_mm);
    s.match_max_height_mm = y.number("match_max_height_mm", 1.0, 100.0, s.match_max_height_mm);
    s.match_half_width_mm = y.number("match_half_width_mm", 20.0, 5000.0, s.match_half_width_mm);
    s.min_score = y.number("min_score", -1.0, 1.0, s.min_score);
    s.mm_per_px = y.number("mm_per_px", 0.1, 20.0, s.mm_per_px);
    s.average_reach_mm = y.number("average_reach_mm", 0.0, 500.0, s.average_reach_mm);
    s.rail_sigma_mm = y.number("rail_sigma_mm", 0.001, 100.0, s.rail_sigma_mm);
    s.match_sigma_mm = y.number("match_sigma_mm", 0.001, 100.0, s.match_sigma_mm);
    s.self_calibrate = y.boolean("self_calibrate", s.self_calibrate);
    s.height_sigma_mm = y.number("height_sigma_mm", 0.01, 500.0, s.height_sigma_mm);
    s.depth_scale_sigma = y.number("depth_scale_sigma", 1e-5, 1.0, s.depth_scale_sigma);
    s.rail_scale_sigma = y.number("rail_scale_sigma", 1e-5, 1.0, s.rail_scale_sigma);
    s.solve_rail_scale = y.boolean("solve_rail_scale", s.solve_rail_scale);
    s.solve_yaw = y.boolean("solve_yaw", s.solve_yaw);
    s.bin_width_mm = y.number("bin_width_mm", 0.0, 5000.0, s.bin_width_mm);
    s.bin_width_sigma_mm = y.number("bin_width_sigma_mm", 0.01, 100.0, s.bin_width_sigma_mm);
    s.rail_scale_min_error = y.number("rail_scale_min_error", 0.0, 0.05, s.rail_scale_min_error);
    s.rail_scale_carry_sigma = y.number("rail_scale_carry_sigma", 1e-6, 1.0, s.rail_scale_carry_sigma);
    s.drift_sigma_mm_per_m = y.number("drift_sigma_mm_per_m", 0.001, 1000.0, s.drift_sigma_mm_per_m);
    s.drift_carry_sigma_mm_per_m = y.number("drift_carry_sigma_mm_per_m", 0.001, 1000.0, s.drift_carry_sigma_mm_per_m);
    y.reject_unknown_keys();
    return s;
}

SegmentSettings parse_segment(const YamlMap& y) {
    SegmentSettings s;
    s.method = y.choice("method", {"watershed", "rd-guidenet"}, s.method);
    s.max_cap_diameter_mm = y.number("max_cap_diameter_mm", 5.0, 500.0, s.max_cap_diameter_mm);
    s.min_cap_area_mm2 = y.number("min_cap_area_mm2", 0.0, 10000.0, s.min_cap_area_mm2);
    s.min_cap_edge_mm = y.number("min_cap_edge_mm", 0.0, 100.0, s.min_cap_edge_mm);
    s.cap_colour_share = y.number("cap_colour_share", 0.0, 1.0, s.cap_colour_share);
    s.min_dynamic_mm = y.number("min_dynamic_mm", 0.0, 100.0, s.min_dynamic_mm);
    s.split_min_dynamic_mm = y.number("split_min_dynamic_mm", 0.0, 100.0, s.split_min_dynamic_mm);
    s.reclaim_grow_mm = y.number("reclaim_grow_mm", 0.0, 20.0, s.reclaim_grow_mm);
    s.max_unmeasured_share = y.number("max_unmeasured_share", 0.0, 1.0, s.max_unmeasured_share);
    if (y.is_map("far_side_loss_share")) {
        const YamlMap share = y.map("far_side_loss_share");
        s.far_side_loss_share_stereo = share.number("stereo", 0.0, 1.0, s.far_side_loss_share_stereo);
        s.far_side_loss_share_synthetic = share.number("synthetic", 0.0, 1.0, s.far_side_loss_share_synthetic);
        share.reject_unknown_keys();
    } else if (y.has("far_side_loss_share")) {
        // One number, as configs before the per-engine shares had it: every engine.
        s.far_side_loss_share_stereo = s.far_side_loss_share_synthetic = y.number("far_side_loss_share", 0.0, 1.0);
    }
    s.cap_top_smooth_mm = y.number("cap_top_smooth_mm", 0.0, 50.0, s.cap_top_smooth_mm);
    s.shading_max_shift_mm = y.number("shading_max_shift_mm", 0.0, 10.0, s.shading_max_shift_mm);
    s.shading_min_cap_area_mm2 = y.number("shading_min_cap_area_mm2", 0.0, 10000.0, s.shading_min_cap_area_mm2);
    s.shading_min_caps = y.integer("shading_min_caps", 1, 100000, s.shading_min_caps);
    s.smooth_sigma_mm = y.number("smooth_sigma_mm", 0.1, 20.0, s.smooth_sigma_mm);
    s.edge_distance_weight = y.number("edge_distance_weight", 0.0, 10.0, s.edge_distance_weight);
    s.structure_run_mm = y.number("structure_run_mm", 10.0, 10000.0, s.structure_run_mm);
    s.min_marker_separation_mm = y.number("min_marker_separation_mm", 0.0, 500.0, s.min_marker_separation_mm);
    y.reject_unknown_keys();
    return s;
}

// Ranges: the issue-15 variation (roll and pitch 1 deg, yaw 0.5, drift 5 mm
// across the rail, rail scale 0.5 %, depth 1 % and 3 mm) with room to spare.
SimRigConfig parse_sim_rig(const YamlMap& y) {
    SimRigConfig r;
    r.height_error_mm = y.number("height_error_mm", -50.0, 50.0, r.height_error_mm);
    r.roll_deg = y.number("roll_deg", -3.0, 3.0, r.roll_deg);
    r.pitch_deg = y.number("pitch_deg", -3.0, 3.0, r.pitch_deg);
    r.yaw_deg = y.number("yaw_deg", -2.0, 2.0, r.yaw_deg);
    if (y.has("drift_mm_per_m"))
        r.drift_mm_per_m = y.number("drift_mm_per_m", -20.0, 20.0);
    r.rail_scale_error = y.number("rail_scale_error", -0.02, 0.02, r.rail_scale_error);
    r.depth_scale_error = y.number("depth_scale_error", -0.03, 0.03, r.depth_scale_error);
    r.depth_offset_mm = y.number("depth_offset_mm", -10.0, 10.0, r.depth_offset_mm);
    y.reject_unknown_keys();
    return r;
}

SimulatorConfig parse_simulator(const YamlMap& y) {
    SimulatorConfig s;
    s.scenario = y.choice("scenario", {"default", "dense"}, s.scenario);
    s.cap_height_scale = y.number("cap_height_scale", 0.5, 2.0, s.cap_height_scale);
    s.depth = y.choice("depth", {"synthetic", "stereo"}, s.depth);
    s.renderer = y.choice("renderer", {"raster", "raymarch"}, s.renderer);
    if (auto m = y.optional_map("rig"))
        s.rig = parse_sim_rig(*m);
    s.seed = y.integer("seed", 0, 2147483647, static_cast<int>(s.seed));
    s.start_h = y.number("start_h", 0.0, 10000.0, s.start_h);
    s.bed_time_scale = y.number("bed_time_scale", 0.0, 1e6, s.bed_time_scale);
    s.stall_grab = y.integer("stall_grab", 0, 2147483647, s.stall_grab);
    s.stall_s = y.number("stall_s", 0.0, 3600.0, s.stall_s);
    y.reject_unknown_keys();
    return s;
}

// A topic segment: no wildcards, no separators, nothing a shell or a
// consumer's parser trips on.
bool valid_segment(const std::string& s) {
    if (s.empty() || s.size() > 64)
        return false;
    for (const char ch : s)
        if (!(std::isalnum(static_cast<unsigned char>(ch)) || ch == '-' || ch == '_'))
            return false;
    return true;
}

MqttConfig parse_mqtt(const YamlMap& y, bool needs_room) {
    MqttConfig q;
    q.enabled = y.boolean("enabled", q.enabled);
    q.host = y.string("host", q.host);
    q.room = y.string("room", "");
    q.client_id = y.string("client_id", "");
    q.topic_prefix = y.string("topic_prefix", q.topic_prefix);
    q.username = y.string("username", "");
    q.password_file = y.string("password_file", "");
    q.ca_file = y.string("ca_file", "");
    q.cert_file = y.string("cert_file", "");
    q.key_file = y.string("key_file", "");
    q.port = y.integer("port", 1, 65535, q.ca_file.empty() ? 1883 : 8883);
    q.allow_plaintext = y.boolean("allow_plaintext", q.allow_plaintext);
    q.keepalive_s = y.number("keepalive_s", 5.0, 3600.0, q.keepalive_s);
    q.ack_timeout_s = y.number("ack_timeout_s", 0.1, 3600.0, q.ack_timeout_s);
    q.reconnect_max_s = y.number("reconnect_max_s", 0.1, 3600.0, q.reconnect_max_s);
    q.outbox_max_mb = y.number("outbox_max_mb", 0.01, 1e6, q.outbox_max_mb);
    q.inflight = y.integer("inflight", 1, 1000, q.inflight);
    q.discovery = y.boolean("discovery", q.discovery);
    q.discovery_prefix = y.string("discovery_prefix", q.discovery_prefix);
    if (q.host.empty())
        y.fail("host", "must name the broker");
    if (!valid_segment(q.topic_prefix))
        y.fail("topic_prefix", "expected letters, digits, '-' or '_', got '" + q.topic_prefix + "'");
    if (!valid_segment(q.discovery_prefix))
        y.fail("discovery_prefix", "expected letters, digits, '-' or '_', got '" + q.discovery_prefix + "'");
    if (needs_room && q.enabled && !valid_segment(q.room))
        y.fail("room", "required when enabled: this room's name in topics (letters, digits, '-' or '_'), got '" +
                           q.room + "'");
    if (!q.room.empty() && !valid_segment(q.room))
        y.fail("room", "expected letters, digits, '-' or '_', got '" + q.room + "'");
    if (q.cert_file.empty() != q.key_file.empty())
        y.fail(q.cert_file.empty() ? "cert_file" : "key_file", "cert_file and key_file go together");
    if (!q.cert_file.empty() && q.ca_file.empty())
        y.fail("ca_file", "required with a client certificate (TLS needs the broker's CA)");
    // Names, passwords and every payload cross the farm's network in the
    // clear without TLS: off loopback that takes saying so.
    if (q.ca_file.empty() && !is_loopback(q.host) && !q.allow_plaintext)
        y.fail("ca_file", "the broker " + q.host +
                              " is not on this machine: set ca_file for TLS, or allow_plaintext: true to send in the clear");
    y.reject_unknown_keys();
    return q;
}

} // namespace

Config parse_config(const std::string& text, const std::string& source_name) {
    const YamlMap root = YamlMap::parse(text, source_name);
    Config c;
    c.source = source_name;
    if (auto m = root.optional_map("camera"))
        c.camera = parse_camera(*m);
    if (auto m = root.optional_map("rail"))
        c.rail = parse_rail(*m);
    if (auto m = root.optional_map("light"))
        c.light = parse_light(*m);
    if (root.has("switches"))
        for (const YamlMap& m : root.list_of_maps("switches"))
            c.switches.push_back(parse_switch(m));
    if (auto m = root.optional_map("bed"))
        c.bed = parse_bed(*m);
    if (auto m = root.optional_map("stitch"))
        c.stitch = parse_stitch(*m, c.camera);
    if (auto m = root.optional_map("segment"))
        c.segment = parse_segment(*m);
    if (auto m = root.optional_map("simulator"))
        c.simulator = parse_simulator(*m);
    if (auto m = root.optional_map("schedule")) {
        // Down to 0.6 s, so the simulator can run scans back to back in tests.
        c.schedule.interval_min = m->number("interval_min", 0.01, 1440.0, c.schedule.interval_min);
        c.schedule.reinit_after_failures = m->integer("reinit_after_failures", 1, 1000, c.schedule.reinit_after_failures);
        c.schedule.processing_stall_s = m->number("processing_stall_s", 0.0, 86400.0, c.schedule.processing_stall_s);
        c.schedule.clock_sync = m->choice("clock_sync", {"auto", "timesyncd", "adjtimex", "off"}, c.schedule.clock_sync);
        c.schedule.clock_synced_file = m->string("clock_synced_file", c.schedule.clock_synced_file.string());
        m->reject_unknown_keys();
    }
    if (auto m = root.optional_map("storage")) {
        c.storage.state_dir = m->string("state_dir", c.storage.state_dir.string());
        c.storage.min_free_mb = m->number("min_free_mb", 0.0, 1e7, c.storage.min_free_mb);
        c.storage.reserve_mb = m->number("reserve_mb", 0.0, 1000.0, c.storage.reserve_mb);
        const auto tier = [](const YamlMap& t, RetentionConfig r) {
            r.max_age_h = t.number("max_age_h", 0.0, 1e6, r.max_age_h);
            r.max_mb = t.number("max_mb", 0.0, 1e9, r.max_mb);
            return r;
        };
        if (auto t = m->optional_map("raw_frames")) {
            c.storage.keep_raw_frames = t->boolean("keep", c.storage.keep_raw_frames);
            c.storage.raw_frames = tier(*t, c.storage.raw_frames);
            t->reject_unknown_keys();
        }
        if (auto t = m->optional_map("exports")) {
            c.storage.exports = tier(*t, c.storage.exports);
            t->reject_unknown_keys();
        }
        m->reject_unknown_keys();
    }
    if (auto m = root.optional_map("api")) {
        c.api.enabled = m->boolean("enabled", c.api.enabled);
        c.api.bind = m->string("bind", c.api.bind);
        c.api.port = m->integer("port", 0, 65535, c.api.port);
        c.api.token = m->string("token", "");
        c.api.requests_per_s = m->number("requests_per_s", 0.1, 10000.0, c.api.requests_per_s);
        if (c.api.enabled && !is_loopback(c.api.bind) && c.api.token.empty())
            m->fail("token", "required when bind (" + c.api.bind + ") reaches beyond this machine");
        m->reject_unknown_keys();
    }
    if (auto m = root.optional_map("mqtt"))
        c.mqtt = parse_mqtt(*m, true);
    if (auto m = root.optional_map("farm")) {
        c.farm.postgres = m->string("postgres", "");
        c.farm.stale_after_min = m->number("stale_after_min", 1.0, 1e6, c.farm.stale_after_min);
        m->reject_unknown_keys();
    }
    root.reject_unknown_keys();
    return c;
}

Config load_config(const std::filesystem::path& file) {
    return parse_config(storage::read_text_file(file), file.string());
}

Config default_config() { return parse_config(embedded_sim_yaml(), "<embedded config/sim.yaml>"); }

std::string depth_engine(const Config& config) {
    return config.camera.backend == "zed" ? "stereo" : config.simulator.depth;
}

Config config_from_option(const std::optional<std::filesystem::path>& file) {
    return file ? load_config(*file) : default_config();
}

} // namespace capwatch::app
