#pragma once
// stitch.json: how one scan's frames were put together (pair matches,
// camera positions, the rig solve and its residuals, height coverage), for
// `capwatch stitch` and beside every scan export.

#include "capwatch/pipeline/stitch.h"

#include <nlohmann/json.hpp>

#include <string>

namespace capwatch::app {

// Share of the mosaic's cells whose height was measured, filled in from
// neighbours, or is unknown.
struct HeightCoverage {
    double measured = 0, filled = 0, unknown = 0;
};
HeightCoverage height_coverage(const pipeline::Mosaic& mosaic);

nlohmann::ordered_json rig_json(const pipeline::RigSolve& rig);

nlohmann::ordered_json stitch_report(const pipeline::Mosaic& mosaic, const std::string& scan_id,
                                     const std::string& method);

} // namespace capwatch::app
