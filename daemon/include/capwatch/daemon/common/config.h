#pragma once
// capwatch configuration: plain structs with physical units in the names,
// parsed from YAML once and validated (unknown keys, types, ranges, required
// fields), so components never read files themselves.

#include <filesystem>
#include <optional>
#include <string>
#include <vector>

namespace capwatch::app {

struct CameraConfig {
    std::string backend = "sim";        // sim | zed | replay
    std::string device;                 // zed: V4L2 device
    std::string calibration_file;       // zed: SN<serial>.conf
    std::string replay_set;             // replay: capture set folder
    int width = 1280, height = 720;     // px
    double fx = 693.0, fy = 693.0;      // px
    double cx = 639.5, cy = 359.5;      // px
    double depth_unit_mm = 0.1;
    double height_mm = 749.0;           // optical centre above the casing
    double baseline_mm = 63.0;
    // zed:
    std::string serial;                 // device auto: the camera's serial (empty: any ZED)
    double fps = 15.0;
    int exposure = -1, gain = -1;       // fixed V4L2 values (>= 0); the panel is the only light
    double min_depth_mm = 450.0, max_depth_mm = 1100.0; // the stereo search covers this
    double specular_fill_radius_mm = 15.0; // highlight pits on caps up to twice this wide are refilled; 0: off
    double min_texture_dn = 1.5;           // a stereo match needs this RMS grey step along the rows; 0: off
    double grab_timeout_s = 2.0;
    int max_failures = 3;               // failed grabs (recovery included) before "camera lost"
};

struct RailConfig {
    std::string backend = "sim";        // sim | grbl
    std::string port;                   // grbl: tty path or "auto"
    int baud = 115200;
    double first_stop_mm = 0.0;
    int stops = 17;
    double spacing_mm = 60.0;
    double travel_mm = 1000.0;
    double feed_mm_per_min = 3000.0;
    double settle_s = 0.5;
    bool home_each_scan = false;
    // grbl (and sim, which runs the same driver against a simulated GRBL):
    std::string usb_id;                 // port auto: "VID:PID[:SERIAL]"; empty = any Arduino/USB-serial
    std::string axis = "Y";             // GRBL axis of the rail's stepper
    double accel_mm_per_s2 = 200.0;     // expected $12x, and move timeouts
    double steps_per_mm = 80.0;         // expected $10x
    bool homing = true;                 // $H at start-up (and each scan with home_each_scan)
    bool home_at_max = false;           // the homing switch is at travel_mm, not at 0
    bool allow_unlock = false;          // $X after an alarm when homing is off
    bool write_settings = false;        // write $10x/$11x/$12x/$13x/$22 when they differ
    double park_mm = 0.0;               // where the rail waits between scans
    double position_tolerance_mm = 0.05;
    double banner_timeout_s = 3.0;
    double reply_timeout_s = 2.0;
    double homing_timeout_s = 60.0;
    double sim_speedup = 1.0;           // sim: simulated seconds per real second
    int sim_garbage_every_n_lines = 0;  // sim fault: a line of noise before every n-th GRBL reply (0: never)
    int sim_alarm_on_move = 0;          // sim fault: ALARM:1 (hard limit) during the n-th move (0: never)
    double stop_mm(int i) const { return first_stop_mm + i * spacing_mm; }
};

struct LightConfig {
    std::string backend = "none";       // none | gpio
    std::string chip;                   // gpio: chip name or path
    std::string line;                   // gpio: offset or line name
    bool active_low = false;
    double warmup_s = 1.0;
};

// A switch input that aborts a scan while asserted: a door, an e-stop.
struct SwitchConfig {
    std::string name;                   // said in the scan's failure reason
    std::string chip, line;             // as for the light
    bool active_low = false;            // asserted when the line reads low
};

struct BedConfig {
    double x_min_mm = -290.0, x_max_mm = 290.0, y_min_mm = -150.0, y_max_mm = 1050.0;
};

struct StitchSettings {
    std::string method = "orthographic"; // orthographic | row-append
    int strip_px = 100;
    double search_x_mm = 4.0, search_y_mm = 6.0;
    double match_strip_mm = 70.0, match_max_height_mm = 8.0;
    double match_half_width_mm = 400.0;
    double min_score = 0.5;
    double mm_per_px = 1.0;
    double rail_sigma_mm = 0.3, match_sigma_mm = 0.1;
    double average_reach_mm = 65.0;
    // The rig solve (pipeline::StitchConfig).
    bool self_calibrate = true;
    double height_sigma_mm = 2.0, depth_scale_sigma = 0.01, rail_scale_sigma = 0.005;
    bool solve_rail_scale = true, solve_yaw = true;
    double bin_width_mm = 0.0, bin_width_sigma_mm = 0.5;
    double rail_scale_min_error = 0.001, rail_scale_carry_sigma = 0.0002;
    double drift_sigma_mm_per_m = 10.0;
    double drift_carry_sigma_mm_per_m = 0.5;
};

struct SegmentSettings {
    std::string method = "watershed";   // watershed | rd-guidenet (the paper's)
    double max_cap_diameter_mm = 70.0;
    double min_cap_area_mm2 = 40.0;
    double min_cap_edge_mm = 3.0;
    double cap_colour_share = 0.22;
    double min_dynamic_mm = 2.2;
    double split_min_dynamic_mm = 0.5;
    double reclaim_grow_mm = 2.0;
    double max_unmeasured_share = 0.5;
    // refit_far_sides()'s share, by the depth engine that made the frames
    // (depth_engine() below); each is measured on that engine's frames.
    double far_side_loss_share_stereo = 0.0;
    double far_side_loss_share_synthetic = 0.106;
    double cap_top_smooth_mm = 5.0;
    double shading_max_shift_mm = 1.5;
    double shading_min_cap_area_mm2 = 150.0;
    int shading_min_caps = 12;
    double smooth_sigma_mm = 1.0;
    double edge_distance_weight = 1.0;
    double structure_run_mm = 100.0;
    double min_marker_separation_mm = 19.5; // rd-guidenet
};

// How the simulated rig departs from what it reports (sim::BedScenario::Rig):
// the errors a stitcher must find for itself.
struct SimRigConfig {
    double height_error_mm = 0;         // true optical-centre height minus camera.height_mm
    double roll_deg = 0, pitch_deg = 0, yaw_deg = 0;
    std::optional<double> drift_mm_per_m; // carriage drift across the bed (unset: the preset's)
    double rail_scale_error = 0;        // true travel / reported travel - 1
    double depth_scale_error = 0;       // reported Z / true Z - 1
    double depth_offset_mm = 0;         // added to every reported Z
};

struct SimulatorConfig {
    std::string scenario = "default";
    double cap_height_scale = 1.0;      // cap tops and stems times this
    std::string depth = "synthetic";    // synthetic | stereo (the ZED backend's matcher on rendered pairs)
    std::string renderer = "raster";    // raster (meshes) | raymarch (the height field, sim::RayMarcher)
    SimRigConfig rig;
    long long seed = 1;
    double start_h = 26.0;
    double bed_time_scale = 1.0;        // capwatchd on the simulator: bed seconds per real second
    int stall_grab = 0;                 // fault: the n-th grab of the simulated camera stalls ...
    double stall_s = 0;                 //   ... this long (past camera.grab_timeout_s: a timeout)
};

struct ScheduleConfig {
    double interval_min = 10.0;
    int reinit_after_failures = 3;      // consecutive failed scans before the drivers are re-initialised
    double processing_stall_s = 0;      // a scan processing longer holds back the watchdog pings
                                        //   (0: two intervals, at least 60 s)
    // How to tell whether the clock is synchronised (clock.h): auto,
    // timesyncd (the flag file below), adjtimex (the kernel's STA_UNSYNC) or off.
    std::string clock_sync = "auto";
    std::filesystem::path clock_synced_file = "/run/systemd/timesync/synchronized";
};

// How long one tier of files beside the database is kept (0: no limit).
struct RetentionConfig {
    double max_age_h = 0;
    double max_mb = 0;
};

struct StorageConfig {
    std::filesystem::path state_dir = "capwatch-state";
    // The self-test fails below this much free space in state_dir; while
    // scanning, retention removes raw frames, then old exports, to stay above.
    double min_free_mb = 200.0;
    // Held back on that disk (state_dir/reserve), so that on a full disk the
    // row recording a failed scan can still be written.
    double reserve_mb = 2.0;
    bool keep_raw_frames = false;       // each scan's camera frames, as a capture set under raw/
    RetentionConfig raw_frames{24.0, 4000.0};
    RetentionConfig exports{24.0 * 90, 20000.0}; // mosaics, overlays, labels, scan.json
    std::filesystem::path db_file() const { return state_dir / "growth.db"; }
    std::filesystem::path export_root() const { return state_dir / "exports"; }
    std::filesystem::path raw_root() const { return state_dir / "raw"; }
};

struct ApiConfig {
    bool enabled = true;
    std::string bind = "127.0.0.1";     // any other address needs a token
    int port = 8080;                    // 0: any free port
    std::string token;                  // bearer token; required off loopback
    double requests_per_s = 20.0;       // per client address
};

// The room's MQTT link (daemon/README.md, "MQTT"). Off by default: a room on
// its own needs no broker.
struct MqttConfig {
    bool enabled = false;
    std::string host = "127.0.0.1";
    int port = 1883;                    // 8883 is the usual port with TLS
    std::string room;                   // this room's topic segment, capwatch/<room>/...
    std::string client_id;              // empty: capwatch-<room>
    std::string topic_prefix = "capwatch";
    std::string username;
    std::string password_file;          // the password, read once at start (keeps it out of the config)
    std::string ca_file;                // TLS: the broker's CA (PEM); set = TLS on
    std::string cert_file, key_file;    // TLS: this room's client certificate, if the broker asks for one
    bool allow_plaintext = false;       // needed for a broker off loopback without TLS
    double keepalive_s = 30.0;          // pings on a quiet connection (libmosquitto: at least 5 s)
    double ack_timeout_s = 20.0;        // a message unacknowledged this long: the connection is stalled
    double reconnect_max_s = 30.0;      // back-off between connection attempts, doubling up to this
    double outbox_max_mb = 50.0;        // past it the oldest unsent scan summaries are dropped (never events)
    int inflight = 20;                  // messages sent and not yet acknowledged
    bool discovery = true;              // Home Assistant MQTT discovery configs
    std::string discovery_prefix = "homeassistant";
    std::string topic(const std::string& leaf) const { return topic_prefix + "/" + room + "/" + leaf; }
    std::string effective_client_id(const std::string& fallback) const { return client_id.empty() ? fallback : client_id; }
};

// The farm view (`capwatch farm`): every room's messages into PostgreSQL.
struct FarmConfig {
    std::string postgres;               // libpq connection string; empty: libpq's PG* environment
    double stale_after_min = 30.0;      // a room whose last scan is older is stale
};

struct Config {
    std::string source;                 // file it came from, or "<embedded sim.yaml>"
    CameraConfig camera;
    RailConfig rail;
    LightConfig light;
    std::vector<SwitchConfig> switches;
    BedConfig bed;
    StitchSettings stitch;
    SegmentSettings segment;
    SimulatorConfig simulator;
    ScheduleConfig schedule;
    StorageConfig storage;
    ApiConfig api;
    MqttConfig mqtt;
    FarmConfig farm;
};

// Throws storage::FormatError naming file, line, key path and expectation.
Config load_config(const std::filesystem::path& file);
Config parse_config(const std::string& yaml_text, const std::string& source_name);
// The embedded config/sim.yaml.
Config default_config();
const std::string& embedded_sim_yaml();
// --config FILE if given, else the embedded default.
Config config_from_option(const std::optional<std::filesystem::path>& file);

// The depth engine that makes the frames, or made a replayed set's:
// "stereo" (the zed backend's matcher: camera.backend zed, or
// simulator.depth stereo) or "synthetic" (the simulator's model).
std::string depth_engine(const Config& config);

} // namespace capwatch::app
