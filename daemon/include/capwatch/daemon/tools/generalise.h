#pragma once
// The generalisation suite (issue 15): simulated rigs and beds whose seeds
// and settings were fixed before any of them was run, each simulated,
// replayed (capwatch's method and the paper's) and scored. The variants
// are listed in the README; nothing may be tuned on their seeds.

#include "capwatch/daemon/cli/commands.h"
#include "capwatch/daemon/common/config.h"

#include <string>
#include <vector>

namespace capwatch::app {

struct GeneraliseVariant {
    std::string name;
    std::string what;        // for the table's legend
    SimulateOptions options; // seed, scenario, camera, rig and bed knobs
};

// The fixed list (seeds 9001-9015).
std::vector<GeneraliseVariant> generalise_variants();

struct GeneraliseOptions {
    int scans = 24;                  // per variant; 20 min apart from bed hour 30: a picking session at 34 h
    std::vector<std::string> only;   // variant names (empty: all)
    bool keep = false;               // keep the capture sets and exports
};

// Prints one row per variant and method, and the worst figure of each
// column; returns 0.
int run_generalise(const Config& config, const GeneraliseOptions& options);

} // namespace capwatch::app
