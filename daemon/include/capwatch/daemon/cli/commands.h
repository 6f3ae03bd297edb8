#pragma once
// The `capwatch` subcommands. Each returns the process exit code; errors in
// input files throw storage::FormatError / IoError, caught in main().

#include "capwatch/daemon/common/config.h"

#include <filesystem>
#include <optional>
#include <string>

namespace capwatch::app {

struct SimulateOptions {
    std::filesystem::path out;
    int scans = 3;
    std::optional<long long> seed;
    std::optional<std::string> scenario;
    std::optional<double> start_h;
    std::optional<double> interval_min;
    std::string start_time = "2025-03-18T08:00:00Z"; // wall time of bed time start_h
    int threads = 0;
    // Scenario knobs over the preset (unset: the preset's value).
    std::optional<int> caps;                  // caps that pin during the flush
    std::optional<double> cluster_share;      // share of caps in clusters, 0..1
    std::optional<double> cluster_size;       // mean caps per cluster
    std::optional<double> growth_rate_per_h;  // logistic rate of the diameter
    std::optional<double> depth_noise_scale;  // 1 = ~1.3 mm at 0.75 m
    std::optional<double> dark_frame_share;   // frames that come out black
    std::optional<double> cap_height_scale;   // cap tops and stems times this
    std::optional<std::string> depth;         // synthetic | stereo
    std::optional<std::string> renderer;      // raster | raymarch
    bool no_picking = false;
    bool quiet = false;                       // no line per scan (the bench's suites)
    // The camera as its calibration reports it (over camera.* in the config).
    std::optional<double> fx, fy, cx, cy, camera_height_mm;
    // The rig as it really is (over simulator.rig.*): errors nothing reports.
    std::optional<double> height_error_mm, roll_deg, pitch_deg, yaw_deg, drift_mm_per_m, rail_scale_error,
        depth_scale_error, depth_offset_mm;
};

int run_simulate(const Config& config, const SimulateOptions& options);

struct StitchOptions {
    std::filesystem::path scan_dir;
    std::filesystem::path out;
    std::optional<std::string> method;
};

int run_stitch(const Config& config, const StitchOptions& options);

struct SegmentOptions {
    std::filesystem::path input;           // a scan folder, or a capture set (every scan)
    std::filesystem::path out;             // export root: <out>/<scan_id>/
    std::optional<std::string> method;     // overrides segment.method
    std::optional<std::string> depth;      // the frames' depth engine: overrides simulator.depth
    int threads = 0;                       // frame decoding threads (0: all cores)
};

int run_segment(const Config& config, const SegmentOptions& options);

struct EvalOptions {
    std::filesystem::path capture_set;
    std::filesystem::path exports;
    bool json = false;
    double ignore_area_mm2 = 80.0;
};

int run_eval(const Config& config, const EvalOptions& options);

struct ReplayOptions {
    std::filesystem::path capture_set;
    std::optional<std::filesystem::path> db;       // default: <state_dir>/growth.db
    std::optional<std::filesystem::path> exports;  // default: <state_dir>/exports
    std::optional<std::string> track_method;       // bed | iou (the paper's)
    std::optional<std::string> depth;              // the frames' depth engine: overrides simulator.depth
    int threads = 0;
    bool quiet = false;                            // no line per scan (the bench's suites)
};

int run_replay(const Config& config, const ReplayOptions& options);

enum class OutputFormat { Table, Json, Csv };

struct QueryOptions {
    std::optional<std::filesystem::path> db;
    OutputFormat format = OutputFormat::Table;
    std::optional<std::string> state;  // mushrooms: growing | ready | harvested | lost
    int id = 0;                        // history
    int last = 0;                      // scans: 0 = all
    std::filesystem::path csv_dir;     // export: where the CSV files go
};

int run_mushrooms(const Config& config, const QueryOptions& options);
int run_history(const Config& config, const QueryOptions& options);
int run_harvest(const Config& config, const QueryOptions& options); // ready ones in rail order
int run_scans(const Config& config, const QueryOptions& options);
int run_export(const Config& config, const QueryOptions& options);

// The API and web page over a database and export folder, without the
// scan loop: for a replayed set, or a copy of a rig's state on a laptop.
// Serves until SIGINT or SIGTERM.
struct ServeOptions {
    std::optional<std::filesystem::path> db;       // default: <state_dir>/growth.db
    std::optional<std::filesystem::path> exports;  // default: <state_dir>/exports
    std::optional<std::string> bind;               // default: api.bind
    std::optional<int> port;                       // default: api.port; 0 picks a free one
};

int run_serve(const Config& config, const ServeOptions& options);

// Bring-up of a new rig: the rail alone.
struct RailCommand {
    std::string action;                 // status | home | move | scan
    double mm = 0;                      // move: target in rail mm
};

int run_rail(const Config& config, const RailCommand& command);

// Bring-up: one frame from the camera, the light on around it.
struct CameraCommand {
    std::string action;                 // grab
    std::filesystem::path out;          // rgb.png, depth.png (capture-format units), frame.yaml
    std::optional<double> rail_mm;      // where the (sim, replay) camera is; default the first stop
};

int run_camera(const Config& config, const CameraCommand& command);

// The farm view (issue: many rooms): ingest every room's MQTT messages into
// PostgreSQL, and read the farm's harvest plan, its rooms, one cap's history.
struct FarmOptions {
    std::string action;                       // ingest | plan | rooms | history
    std::optional<std::string> postgres;      // overrides farm.postgres
    std::optional<std::string> broker_host;   // overrides mqtt.host
    std::optional<int> broker_port;           // overrides mqtt.port
    double run_for_s = 0;                     // ingest: stop after this long (0: until SIGTERM)
    double idle_exit_s = 0;                   // ingest: stop once quiet this long (0: never)
    std::optional<std::string> at;            // plan: forecast for this UTC time (default: now)
    std::optional<double> stale_after_min;    // rooms: overrides farm.stale_after_min
    bool stale_only = false;                  // rooms: only those needing attention
    bool json = false;
    std::string room;                         // history
    int id = 0;                               // history
};

int run_farm(const Config& config, const FarmOptions& options);

} // namespace capwatch::app
