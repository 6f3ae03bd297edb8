// capwatch: the command-line front end for people, scripts and bring-up.
#include "capwatch/daemon/common/allocator.h"
#include "capwatch/daemon/cli/commands.h"
#include "capwatch/daemon/common/config.h"
#include "capwatch/storage/errors.h"

#include <CLI/CLI.hpp>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cstdio>
#include <string>

int main(int argc, char** argv) {
    using namespace capwatch;
    app::keep_scan_buffers();
    CLI::App cli{"capwatch: watches a bed of button mushrooms grow"};
    cli.require_subcommand(1);
    // Options of the whole program (--config) may follow the subcommand;
    // subcommands inherit this when they are added below.
    cli.fallthrough();
    std::optional<std::filesystem::path> config_file;
    std::string log_level = "info";
    cli.add_option("--config", config_file, "config file (default: the embedded config/sim.yaml)")->check(CLI::ExistingFile);
    cli.add_option("--log-level", log_level, "trace, debug, info, warn, error")
        ->check(CLI::IsMember({"trace", "debug", "info", "warn", "error"}));
    cli.add_flag_callback("--version", [] {
        std::printf("capwatch %s\n", CAPWATCH_VERSION_TEXT);
        std::exit(0);
    }, "print the version");

    app::SimulateOptions sim;
    auto* simulate = cli.add_subcommand("simulate", "write a capture set of the simulated bed");
    simulate->add_option("--out", sim.out, "capture set folder to create")->required();
    simulate->add_option("--scans", sim.scans, "number of scans")->check(CLI::Range(1, 100000));
    simulate->add_option("--seed", sim.seed, "scenario seed");
    simulate->add_option("--scenario", sim.scenario, "scenario preset")->check(CLI::IsMember({"default", "dense"}));
    simulate->add_option("--interval-min", sim.interval_min, "bed time between scans, min")->check(CLI::Range(0.1, 1440.0));
    simulate->add_option("--start-h", sim.start_h, "bed time of the first scan, h into the flush")->check(CLI::Range(0.0, 10000.0));
    simulate->add_option("--start-time", sim.start_time, "wall time of the first scan (UTC)");
    simulate->add_option("--threads", sim.threads, "render threads (0: all cores)")->check(CLI::Range(0, 256));
    simulate->add_option("--caps", sim.caps, "caps that pin during the flush (0: an all-casing bed)")
        ->check(CLI::Range(0, 5000));
    simulate->add_option("--cluster-share", sim.cluster_share, "share of caps that grow in clusters")
        ->check(CLI::Range(0.0, 1.0));
    simulate->add_option("--cluster-size", sim.cluster_size, "mean caps per cluster")->check(CLI::Range(2.0, 30.0));
    simulate->add_option("--growth-rate-per-h", sim.growth_rate_per_h, "logistic growth rate of the diameter")
        ->check(CLI::Range(0.01, 1.0));
    simulate->add_option("--depth-noise-scale", sim.depth_noise_scale, "depth noise, 1 = ~1.3 mm at 0.75 m")
        ->check(CLI::Range(0.0, 20.0));
    simulate->add_option("--dark-frame-share", sim.dark_frame_share, "share of frames that come out black")
        ->check(CLI::Range(0.0, 1.0));
    simulate->add_flag("--no-picking", sim.no_picking, "nobody picks: caps grow to full size");
    simulate->add_option("--cap-height-scale", sim.cap_height_scale, "cap tops and stems times this")
        ->check(CLI::Range(0.5, 2.0));
    simulate->add_option("--depth", sim.depth, "synthetic, or stereo: the ZED backend's matcher on rendered pairs")
        ->check(CLI::IsMember({"synthetic", "stereo"}));
    simulate->add_option("--renderer", sim.renderer,
                         "raster (meshes), or raymarch: the independent ray-marched height field")
        ->check(CLI::IsMember({"raster", "raymarch"}));
    // The camera as its calibration reports it; written to capture.yaml.
    simulate->add_option("--fx", sim.fx, "reported focal length across, px")->check(CLI::Range(100.0, 5000.0));
    simulate->add_option("--fy", sim.fy, "reported focal length along, px")->check(CLI::Range(100.0, 5000.0));
    simulate->add_option("--cx", sim.cx, "reported principal point, px")->check(CLI::Range(0.0, 5000.0));
    simulate->add_option("--cy", sim.cy, "reported principal point, px")->check(CLI::Range(0.0, 5000.0));
    simulate->add_option("--camera-height-mm", sim.camera_height_mm, "reported optical centre above the casing")
        ->check(CLI::Range(300.0, 1500.0));
    // The rig as it really is: nothing in the capture set reports these.
    simulate->add_option("--height-error-mm", sim.height_error_mm, "true height minus the reported one")
        ->check(CLI::Range(-50.0, 50.0));
    simulate->add_option("--roll-deg", sim.roll_deg, "camera roll about the rail")->check(CLI::Range(-3.0, 3.0));
    simulate->add_option("--pitch-deg", sim.pitch_deg, "camera pitch about the cross-bed axis")
        ->check(CLI::Range(-3.0, 3.0));
    simulate->add_option("--yaw-deg", sim.yaw_deg, "camera yaw about the optical axis")->check(CLI::Range(-2.0, 2.0));
    simulate->add_option("--drift-mm-per-m", sim.drift_mm_per_m, "carriage drift across the bed per metre of rail")
        ->check(CLI::Range(-20.0, 20.0));
    simulate->add_option("--rail-scale-error", sim.rail_scale_error, "true travel / reported travel - 1")
        ->check(CLI::Range(-0.02, 0.02));
    simulate->add_option("--depth-scale-error", sim.depth_scale_error, "reported depth / true depth - 1")
        ->check(CLI::Range(-0.03, 0.03));
    simulate->add_option("--depth-offset-mm", sim.depth_offset_mm, "added to every reported depth")
        ->check(CLI::Range(-10.0, 10.0));

    app::StitchOptions st;
    auto* stitch = cli.add_subcommand("stitch", "stitch one scan of a capture set into a mosaic");
    stitch->add_option("SCAN_DIR", st.scan_dir, "a scan folder: <set>/scans/<scan_id>")->required();
    stitch->add_option("--out", st.out, "output folder")->required();
    stitch->add_option("--method", st.method, "override stitch.method")
        ->check(CLI::IsMember({"orthographic", "row-append"}));

    // A capture set does not say which depth engine made it; settings
    // measured per engine (segment.far_side_loss_share) need to know.
    const char* const depth_help =
        "the depth engine that made the frames: synthetic or stereo (default: simulator.depth; the zed backend's "
        "are stereo)";
    app::SegmentOptions sg;
    auto* segment = cli.add_subcommand("segment", "stitch and segment scans, writing scan exports");
    segment->add_option("INPUT", sg.input, "a scan folder <set>/scans/<scan_id>, or a capture set (every scan)")
        ->required();
    segment->add_option("--out", sg.out, "export folder: <out>/<scan_id>/{labels.png,scan.json,...}")->required();
    segment->add_option("--method", sg.method, "override segment.method")
        ->check(CLI::IsMember({"watershed", "rd-guidenet"}));
    segment->add_option("--depth", sg.depth, depth_help)->check(CLI::IsMember({"synthetic", "stereo"}));
    segment->add_option("--threads", sg.threads, "frame decoding threads (0: all cores)")->check(CLI::Range(0, 256));

    app::EvalOptions ev;
    auto* eval = cli.add_subcommand("eval", "score scan exports against a capture set's ground truth");
    eval->add_option("CAPTURE_SET", ev.capture_set, "capture set with ground truth")->required();
    eval->add_option("EXPORT_DIR", ev.exports, "folder of scan exports (<scan_id>/scan.json)")->required();
    eval->add_flag("--json", ev.json, "print one JSON object instead of the table");
    eval->add_option("--ignore-area-mm2", ev.ignore_area_mm2, "caps with less visible area are not counted")
        ->check(CLI::Range(0.0, 1e6));

    app::ReplayOptions rp;
    auto* replay = cli.add_subcommand("replay", "stitch, segment, track and store every scan of a capture set");
    replay->add_option("CAPTURE_SET", rp.capture_set, "capture set folder")->required();
    replay->add_option("--db", rp.db, "growth database (default: <storage.state_dir>/growth.db)");
    replay->add_option("--export", rp.exports, "scan export folder (default: <storage.state_dir>/exports)");
    replay->add_option("--track-method", rp.track_method, "bed (default) or iou (the paper's)")
        ->check(CLI::IsMember({"bed", "iou"}));
    replay->add_option("--depth", rp.depth, depth_help)->check(CLI::IsMember({"synthetic", "stereo"}));
    replay->add_option("--threads", rp.threads, "frame decoding threads (0: all cores)")->check(CLI::Range(0, 256));

    app::QueryOptions q;
    std::string format = "table";
    auto add_query = [&](CLI::App* sub) {
        sub->add_option("--db", q.db, "growth database (default: <storage.state_dir>/growth.db)");
        sub->add_flag_callback("--json", [&] { format = "json"; }, "JSON for scripts");
        sub->add_flag_callback("--csv", [&] { format = "csv"; }, "CSV for spreadsheets");
    };
    auto* mushrooms = cli.add_subcommand("mushrooms", "one line per mushroom: state, size, growth, readiness");
    add_query(mushrooms);
    mushrooms->add_option("--state", q.state, "only this state")
        ->check(CLI::IsMember({"growing", "ready", "harvested", "lost"}));
    auto* history = cli.add_subcommand("history", "every observation of one mushroom");
    add_query(history);
    history->add_option("ID", q.id, "mushroom id")->required()->check(CLI::Range(1, 1 << 30));
    auto* harvest = cli.add_subcommand("harvest", "the ready mushrooms in the order along the rail, in bed mm");
    add_query(harvest);
    auto* scans = cli.add_subcommand("scans", "the stored scans");
    add_query(scans);
    scans->add_option("--last", q.last, "only the last N")->check(CLI::Range(1, 1 << 30));

    auto* exporter = cli.add_subcommand("export", "the whole growth database as CSV files");
    exporter->add_option("--db", q.db, "growth database (default: <storage.state_dir>/growth.db)");
    exporter->add_option("--csv", q.csv_dir, "folder for scans.csv, mushrooms.csv, observations.csv, events.csv")
        ->required();

    app::ServeOptions sv;
    auto* serve = cli.add_subcommand("serve", "the HTTP API and web page over a database, without scanning");
    serve->add_option("--db", sv.db, "growth database (default: <storage.state_dir>/growth.db)");
    serve->add_option("--export", sv.exports, "scan export folder (default: <storage.state_dir>/exports)");
    serve->add_option("--bind", sv.bind, "address to listen on (default: api.bind)");
    serve->add_option("--port", sv.port, "port (default: api.port; 0: any free port)")->check(CLI::Range(0, 65535));

    app::RailCommand rc;
    auto* rail = cli.add_subcommand("rail", "bring-up: drive the rail alone (status, home, move MM, scan)");
    rail->add_option("ACTION", rc.action, "status | home | move | scan (every stop, then park)")
        ->required()
        ->check(CLI::IsMember({"status", "home", "move", "scan"}));
    rail->add_option("MM", rc.mm, "move: target in rail mm");

    app::CameraCommand cc;
    auto* camera = cli.add_subcommand("camera", "bring-up: grab one frame from the camera (light on around it)");
    camera->add_option("ACTION", cc.action, "grab")->required()->check(CLI::IsMember({"grab"}));
    camera->add_option("--out", cc.out, "folder for rgb.png, depth.png and frame.yaml")->required();
    camera->add_option("--rail-mm", cc.rail_mm, "rail position of the frame (sim, replay); default the first stop");

    app::FarmOptions fo;
    auto* farm = cli.add_subcommand("farm", "the farm view: every room's MQTT messages in PostgreSQL");
    farm->require_subcommand(1);
    const auto farm_db_option = [&](CLI::App* sub) {
        sub->add_option("--postgres", fo.postgres, "libpq connection string (default: farm.postgres, else PG* variables)");
    };
    auto* farm_ingest = farm->add_subcommand("ingest", "subscribe to <prefix>/+/+ and write every message to PostgreSQL");
    farm_db_option(farm_ingest);
    farm_ingest->add_option("--broker-host", fo.broker_host, "MQTT broker (default: mqtt.host)");
    farm_ingest->add_option("--broker-port", fo.broker_port, "MQTT port (default: mqtt.port)")->check(CLI::Range(1, 65535));
    farm_ingest->add_option("--run-for-s", fo.run_for_s, "stop after this many seconds (0: until SIGTERM)")
        ->check(CLI::Range(0.0, 1e9));
    farm_ingest->add_option("--idle-exit-s", fo.idle_exit_s, "stop once nothing arrived for this long (0: never)")
        ->check(CLI::Range(0.0, 1e9));
    auto* farm_plan = farm->add_subcommand("plan", "per room: caps ready now and forecast ready within 6, 12, 24 h");
    farm_db_option(farm_plan);
    farm_plan->add_option("--at", fo.at, "forecast for this UTC time (default: now)");
    farm_plan->add_flag("--json", fo.json, "JSON for scripts");
    auto* farm_rooms = farm->add_subcommand("rooms", "every room's last scan and state; stale or failed ones flagged");
    farm_db_option(farm_rooms);
    farm_rooms->add_flag("--stale", fo.stale_only, "only rooms that need attention");
    farm_rooms->add_option("--stale-after-min", fo.stale_after_min, "silent this long is stale (default: farm.stale_after_min)")
        ->check(CLI::Range(0.0, 1e9));
    farm_rooms->add_flag("--json", fo.json, "JSON for scripts");
    auto* farm_history = farm->add_subcommand("history", "one mushroom's observations, by room and id");
    farm_db_option(farm_history);
    farm_history->add_option("ROOM", fo.room, "room")->required();
    farm_history->add_option("ID", fo.id, "mushroom id")->required()->check(CLI::Range(1, 1 << 30));
    farm_history->add_flag("--json", fo.json, "JSON for scripts");

    // The first word that is not an option (nor --config's or --log-level's
    // value) names the subcommand. CLI11 would take an unknown one as an
    // extra argument, and `capwatch nosuch --help` would print the help and
    // exit 0: a script's typo would look like success.
    for (int i = 1; i < argc; ++i) {
        const std::string word = argv[i];
        if (word == "--config" || word == "--log-level") {
            ++i;
            continue;
        }
        if (word.starts_with("-"))
            continue;
        const auto subcommands = cli.get_subcommands([](const CLI::App*) { return true; });
        if (std::any_of(subcommands.begin(), subcommands.end(), [&](const CLI::App* sub) { return sub->check_name(word); }))
            break;
        std::string known;
        for (const CLI::App* sub : subcommands)
            known += (known.empty() ? "" : ", ") + sub->get_name();
        std::fprintf(stderr, "capwatch: unknown command '%s'; the commands are: %s\n", word.c_str(), known.c_str());
        return 2;
    }
    CLI11_PARSE(cli, argc, argv);
    if (*rail && rc.action == "move" && rail->count("MM") == 0) {
        std::fprintf(stderr, "capwatch rail move: needs the target, e.g. capwatch rail move 120\n");
        return 2;
    }
    q.format = format == "json" ? app::OutputFormat::Json
               : format == "csv" ? app::OutputFormat::Csv
                                 : app::OutputFormat::Table;

    auto logger = spdlog::stderr_color_mt("capwatch");
    logger->set_pattern("%Y-%m-%dT%H:%M:%S.%e %^%l%$ %v");
    spdlog::set_default_logger(logger);
    spdlog::set_level(spdlog::level::from_str(log_level));

    try {
        const app::Config config = app::config_from_option(config_file);
        if (*simulate)
            return app::run_simulate(config, sim);
        if (*stitch)
            return app::run_stitch(config, st);
        if (*segment)
            return app::run_segment(config, sg);
        if (*eval)
            return app::run_eval(config, ev);
        if (*replay)
            return app::run_replay(config, rp);
        if (*mushrooms)
            return app::run_mushrooms(config, q);
        if (*history)
            return app::run_history(config, q);
        if (*harvest)
            return app::run_harvest(config, q);
        if (*scans)
            return app::run_scans(config, q);
        if (*exporter)
            return app::run_export(config, q);
        if (*serve)
            return app::run_serve(config, sv);
        if (*rail)
            return app::run_rail(config, rc);
        if (*camera)
            return app::run_camera(config, cc);
        if (*farm) {
            for (CLI::App* sub : {farm_ingest, farm_plan, farm_rooms, farm_history})
                if (*sub)
                    fo.action = sub->get_name();
            return app::run_farm(config, fo);
        }
    } catch (const storage::FormatError& e) {
        spdlog::error("{}", e.what());
        return 1;
    } catch (const std::exception& e) {
        spdlog::error("{}", e.what());
        return 1;
    }
    return 2;
}
