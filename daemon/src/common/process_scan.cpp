#include "capwatch/daemon/common/process_scan.h"

#include "capwatch/daemon/common/convert.h"
#include "capwatch/daemon/common/sim_scan.h"
#include "capwatch/daemon/common/stitch_report.h"
#include "capwatch/pipeline/overlay.h"

#include <chrono>

namespace capwatch::app {
using Clock = std::chrono::steady_clock;

namespace {
double ms_since(Clock::time_point t0) {
    return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

pipeline::ViewGeometry view_of(const pipeline::Mosaic& mosaic, const pipeline::PinholeCamera& camera,
                               double baseline_mm) {
    pipeline::ViewGeometry view;
    view.stereo_baseline_mm = baseline_mm;
    view.camera_mm = mosaic.camera_mm;
    view.camera_height_mm = mosaic.rig.solved ? mosaic.rig.height_mm : camera.height_mm;
    return view;
}
} // namespace

std::vector<storage::FrameImages> load_frames(const storage::CaptureSet& set, const storage::ScanInfo& scan,
                                              int threads) {
    std::vector<storage::FrameImages> images(scan.frames.size());
    parallel_for(static_cast<int>(images.size()), threads,
                 [&](int i) { images[static_cast<size_t>(i)] = set.load_frame(scan, static_cast<size_t>(i)); });
    return images;
}

storage::ExportMushroom to_export(const pipeline::CapMeasurement& cap, int id) {
    storage::ExportMushroom m;
    m.id = id;
    m.x_mm = cap.x_mm;
    m.y_mm = cap.y_mm;
    m.cap_diameter_mm = cap.diameter_mm;
    m.cap_height_mm = cap.height_mm;
    m.area_mm2 = cap.area_mm2;
    m.state = "growing";
    m.visible_diameter_mm = cap.visible_diameter_mm;
    m.feret_mm = cap.feret_mm;
    m.circularity = cap.circularity;
    m.flatness = cap.flatness;
    m.hidden_share = cap.hidden_share;
    m.outline_radius_mm.assign(cap.outline_radius_mm.begin(), cap.outline_radius_mm.end());
    return m;
}

ProcessedScan process_scan(const storage::ScanInfo& scan, const std::vector<pipeline::Frame>& frames,
                           const pipeline::PinholeCamera& camera, const pipeline::BedRegion& region,
                           const Config& config, double load_ms, pipeline::Tracker* tracker,
                           pipeline::RigSolve* last_rig) {
    ProcessedScan out;
    const auto t_stitch = Clock::now();
    out.mosaic = pipeline::stitch(frames, camera, region, to_pipeline(config.stitch), last_rig);
    const double stitch_ms = ms_since(t_stitch);
    if (out.mosaic.method == pipeline::StitchMethod::Orthographic && config.stitch.self_calibrate) {
        out.geometry_concern = pipeline::rig_concern(out.mosaic.rig, last_rig);
        if (last_rig && out.mosaic.rig.solved && !out.mosaic.rig.carried)
            *last_rig = out.mosaic.rig;
    }

    const auto t_segment = Clock::now();
    const pipeline::SegmentConfig segment_config = to_pipeline(config.segment, depth_engine(config));
    out.segmentation = pipeline::segment(out.mosaic.rgb, out.mosaic.height_mm, out.mosaic.raster, segment_config);
    // Our tracker's prior: caps the previous scan told apart stay apart, and
    // a cap that still stands where the previous scan saw it is still there.
    if (tracker && tracker->config().method == pipeline::TrackMethod::Bed) {
        pipeline::split_by_previous(out.segmentation, tracker->previous_labels(), tracker->previous_established(),
                                    out.mosaic.raster, segment_config);
        pipeline::reclaim_previous(out.segmentation, tracker->previous_labels(), out.mosaic.raster, segment_config);
    }
    // Last, so that nothing the temporal stages added stands on missing depth either.
    pipeline::drop_unmeasured(out.segmentation, out.mosaic.height_mm, out.mosaic.filled, segment_config);
    // Ours, on the orthographic mosaic: the paper's method is scored as it was.
    if (out.mosaic.method == pipeline::StitchMethod::Orthographic &&
        segment_config.method == pipeline::SegmentMethod::Watershed) {
        pipeline::measure_cap_tops(out.segmentation, out.mosaic.filled, out.mosaic.raster, segment_config);
        out.shading = pipeline::correct_shading(out.segmentation, out.mosaic.height_mm, out.mosaic.filled,
                                                out.mosaic.raster, segment_config);
        pipeline::refit_far_sides(out.segmentation, view_of(out.mosaic, camera, config.camera.baseline_mm),
                                  segment_config);
    }
    const double segment_ms = ms_since(t_segment);

    const auto t_track = Clock::now();
    storage::ScanExport& e = out.exported;
    std::vector<int> id_of_label(out.segmentation.caps.size() + 1, 0);
    for (const auto& cap : out.segmentation.caps)
        id_of_label[static_cast<size_t>(cap.label)] = cap.label;
    if (tracker) {
        out.track = tracker->update(out.segmentation.labels, out.segmentation.caps);
        id_of_label = out.track.id_of_label;
        for (const auto& ev : out.track.events)
            if (ev.kind == pipeline::TrackEventKind::Harvested)
                e.harvested_ids.push_back(ev.id);
    }
    // Labels become ids (lookup table; ids fit 16 bits, as the contract's PNG does).
    cv::Mat1w ids(out.segmentation.labels.size());
    const cv::Mat1i labels = out.segmentation.labels;
    for (int y = 0; y < labels.rows; ++y)
        for (int x = 0; x < labels.cols; ++x)
            ids(y, x) = static_cast<uint16_t>(id_of_label[static_cast<size_t>(labels(y, x))]);
    const double track_ms = ms_since(t_track);

    e.scan_id = scan.scan_id;
    e.started_at = scan.started_at;
    e.raster = to_storage(out.mosaic.raster);
    std::vector<int> drawn_ids;
    for (const auto& cap : out.segmentation.caps) {
        const int id = id_of_label[static_cast<size_t>(cap.label)];
        e.mushrooms.push_back(to_export(cap, id));
        drawn_ids.push_back(id);
    }
    e.labels = ids;
    e.mosaic = out.mosaic.rgb;
    e.overlay = pipeline::draw_overlay(out.mosaic.rgb, out.segmentation.labels, drawn_ids);
    e.timing_ms = {{"load", load_ms}, {"stitch", stitch_ms}, {"segment", segment_ms}, {"track", track_ms}};
    nlohmann::ordered_json report = stitch_report(out.mosaic, scan.scan_id, config.stitch.method);
    // The segmentation's one view-wide correction sits with the rig's.
    report["shading"] = {{"y_mm", out.shading.y_mm}, {"caps", out.shading.caps}, {"applied", out.shading.applied}};
    e.stitch_report = report.dump(2) + "\n";
    for (const auto& w : out.mosaic.warnings)
        e.warnings.push_back("stitch: " + w);
    for (const auto& w : out.segmentation.warnings)
        e.warnings.push_back("segment: " + w);
    return out;
}

} // namespace capwatch::app
