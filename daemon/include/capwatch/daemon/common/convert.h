#pragma once
// Conversions between the libraries' own value types. The libraries never
// include each other; only the daemon knows them all.

#include "capwatch/daemon/common/config.h"
#include "capwatch/drivers/camera.h"
#include "capwatch/drivers/gpio.h"
#include "capwatch/drivers/rail.h"
#include "capwatch/pipeline/segment.h"
#include "capwatch/pipeline/stitch.h"
#include "capwatch/sim/bed_model.h"
#include "capwatch/sim/renderer.h"
#include "capwatch/storage/capture_set.h"

#include <vector>

namespace capwatch::app {

pipeline::PinholeCamera to_pipeline(const storage::CameraInfo& camera);
pipeline::BedRegion to_pipeline(const storage::BedInfo& bed);
pipeline::StitchConfig to_pipeline(const StitchSettings& settings);
// `depth_engine` (depth_engine()) picks the settings measured on that engine.
pipeline::SegmentConfig to_pipeline(const SegmentSettings& settings, const std::string& depth_engine);
storage::RasterInfo to_storage(const pipeline::Raster& raster);
drivers::RailOptions to_drivers(const RailConfig& rail);
drivers::LightOptions to_drivers(const LightConfig& light);
drivers::CameraOptions to_drivers(const CameraConfig& camera); // the zed backend's part; sim and replay add theirs

storage::CaptureInfo capture_info(const Config& config, const std::string& description);
sim::SimCamera to_sim(const CameraConfig& camera);
// The preset named in the config, its seed and start time applied.
sim::BedScenario scenario_of(const SimulatorConfig& simulator);

// Frames of a scan for the pipeline; moves the images out of `images`.
std::vector<pipeline::Frame> to_pipeline_frames(const storage::ScanInfo& scan,
                                                std::vector<storage::FrameImages>&& images);

} // namespace capwatch::app
