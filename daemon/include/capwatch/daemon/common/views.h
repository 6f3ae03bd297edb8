#pragma once
// The growth database as JSON and CSV: one rendering for `capwatch` on the
// command line and for the HTTP API, so scripts see the same fields in both.

#include "capwatch/daemon/common/growth.h"
#include "capwatch/storage/growth_db.h"

#include <nlohmann/json.hpp>

#include <string>
#include <vector>

namespace capwatch::app {

using Json = nlohmann::ordered_json;

Json mushroom_json(const storage::MushroomRow& m, const GrowthFigures& g);
Json observation_json(const storage::ObservationRow& o);
Json history_json(int id, const std::vector<storage::ObservationRow>& rows);
Json scan_json(const storage::ScanRow& s);

// The bed at a glance, for the web page's summary and size histogram: caps
// on the bed, ready now, ready within 12 and 24 h at their growth rates,
// harvested within the day before the last scan, lost, and the diameters of
// the caps on the bed in `bin_mm` bins against the picking size.
Json bed_summary_json(const storage::GrowthDb& db, const ReadinessRule& rule = {}, double bin_mm = 5.0);

inline constexpr const char* kMushroomCsvHeader =
    "id,state,first_seen,last_seen,diameter_mm,height_mm,x_mm,y_mm,growth_mm_per_h,ready,reason";
std::string mushroom_csv(const storage::MushroomRow& m, const GrowthFigures& g);
inline constexpr const char* kHistoryCsvHeader =
    "scan_id,started_at,x_mm,y_mm,diameter_mm,feret_mm,height_mm,area_mm2,flatness";
std::string observation_csv(const storage::ObservationRow& o);

// The harvest list: ready mushrooms in the order a picker on the rail meets
// them (along the rail, then across), as the API and `capwatch harvest` give it.
std::vector<storage::MushroomRow> harvest_order(std::vector<storage::MushroomRow> ready);
Json harvest_json(const std::vector<storage::MushroomRow>& ordered);
inline constexpr const char* kHarvestCsvHeader = "id,x_mm,y_mm,diameter_mm,height_mm,last_seen";
std::string harvest_csv(const storage::MushroomRow& m);

} // namespace capwatch::app
