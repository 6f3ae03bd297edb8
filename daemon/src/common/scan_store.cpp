#include "capwatch/daemon/common/scan_store.h"

#include "capwatch/daemon/common/growth.h"
#include "capwatch/daemon/common/time_text.h"
#include "capwatch/daemon/mqtt/messages.h"

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <cstdio>
#include <map>

namespace capwatch::app {

std::string config_hash(const Config& c) {
    const std::string text = c.stitch.method + "|" + std::to_string(c.stitch.mm_per_px) + "|" + c.segment.method +
                             "|" + std::to_string(c.segment.min_dynamic_mm) + "|" +
                             std::to_string(c.segment.split_min_dynamic_mm) + "|" +
                             std::to_string(c.segment.reclaim_grow_mm) + "|" +
                             std::to_string(c.segment.min_cap_edge_mm) + "|" + std::to_string(c.segment.cap_colour_share);
    uint64_t h = 1469598103934665603ull;
    for (const unsigned char ch : text)
        h = (h ^ ch) * 1099511628211ull;
    char buf[20];
    std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(h));
    return buf;
}

pipeline::Tracker restored_tracker(const storage::GrowthDb& db, const pipeline::TrackConfig& config) {
    pipeline::Tracker tracker(config, db.max_mushroom_id() + 1);
    for (const auto& m : db.open_mushrooms()) {
        pipeline::Track t;
        t.id = m.id;
        t.centre_mm = {m.x_mm, m.y_mm};
        t.diameter_mm = m.diameter_mm;
        tracker.restore(t);
    }
    return tracker;
}

namespace {

storage::ScanRecord record_of(const storage::ScanInfo& info, const std::string& finished_at, const Config& config) {
    storage::ScanRecord rec;
    rec.scan_id = info.scan_id;
    rec.started_at = info.started_at;
    rec.finished_at = finished_at;
    rec.started_s = parse_utc(info.started_at).value_or(0.0);
    rec.frames = static_cast<int>(info.frames.size());
    rec.pipeline_version = CAPWATCH_VERSION;
    rec.config_hash = config_hash(config);
    return rec;
}

// The scan's MQTT messages, built in its transaction (none without MQTT).
storage::OutboxBuilder outbox_of(const storage::GrowthDb& db, const Config& config, const storage::ScanRecord& rec,
                                 const std::vector<storage::EventRecord>& events) {
    if (!config.mqtt.enabled)
        return {};
    std::map<int, std::string> before;
    for (const auto& m : db.open_mushrooms())
        before[m.id] = m.state;
    return [&db, &config, &rec, &events, before = std::move(before)] {
        return mqtt::scan_messages(db, config.mqtt, rec, events, before);
    };
}

} // namespace

size_t store_processed_scan(storage::GrowthDb& db, const storage::ScanInfo& info, const ProcessedScan& p,
                            const Config& config, const std::filesystem::path& export_root,
                            const std::string& capture_reason, std::optional<bool> clock_synced) {
    storage::ScanRecord rec =
        record_of(info, info.frames.empty() ? info.started_at : info.frames.back().captured_at, config);
    rec.clock_synced = clock_synced;
    if (p.mosaic.method == pipeline::StitchMethod::Orthographic && config.stitch.self_calibrate) {
        rec.geometry = p.geometry_concern.empty() ? "ok" : "suspect";
        rec.geometry_note = p.geometry_concern;
    }
    std::vector<std::string> reasons;
    if (!capture_reason.empty())
        reasons.push_back(capture_reason);
    reasons.insert(reasons.end(), p.exported.warnings.begin(), p.exported.warnings.end());
    rec.status = reasons.empty() ? "ok" : "partial";
    for (const auto& w : reasons) {
        if (!rec.reason.empty())
            rec.reason += "; ";
        rec.reason += w;
    }
    nlohmann::ordered_json timing;
    for (const auto& [name, ms] : p.exported.timing_ms)
        timing[name] = ms;
    rec.timing_json = timing.dump();
    rec.export_dir = export_root.empty() ? "" : (export_root / info.scan_id).string();

    const ReadinessRule rule;
    std::vector<storage::ObservationRecord> obs;
    std::vector<storage::MushroomState> states;
    for (const auto& m : p.exported.mushrooms) {
        storage::ObservationRecord o;
        o.mushroom_id = m.id;
        o.x_mm = m.x_mm;
        o.y_mm = m.y_mm;
        o.diameter_mm = m.cap_diameter_mm;
        o.feret_mm = m.feret_mm;
        o.height_mm = m.cap_height_mm;
        o.area_mm2 = m.area_mm2;
        o.flatness = m.flatness;
        o.outline = storage::encode_outline(m.outline_radius_mm);
        obs.push_back(o);
        states.push_back({m.id, m.cap_diameter_mm >= rule.target_diameter_mm ? "ready" : "growing"});
    }
    std::vector<storage::EventRecord> events;
    for (const auto& e : p.track.events) {
        events.push_back({e.id, pipeline::to_string(e.kind)});
        if (e.kind == pipeline::TrackEventKind::Harvested)
            states.push_back({e.id, "harvested"});
        else if (e.kind == pipeline::TrackEventKind::Lost)
            states.push_back({e.id, "lost"});
    }
    // The export's images are written, the scan is committed, and then its
    // scan.json: the export's store time covers both. Once the database
    // holds the scan, a failed scan.json is a missing picture, not a lost
    // scan.
    if (export_root.empty()) {
        db.store_scan(rec, obs, events, states, outbox_of(db, config, rec, events));
        return obs.size();
    }
    bool stored = false;
    try {
        storage::write_scan_export(export_root, p.exported, [&] {
            db.store_scan(rec, obs, events, states, outbox_of(db, config, rec, events));
            stored = true;
        });
    } catch (const std::exception& e) {
        if (!stored)
            throw;
        spdlog::warn("scan {} is stored, but its export is not: {}", info.scan_id, e.what());
    }
    return obs.size();
}

void store_failed_scan(storage::GrowthDb& db, const storage::ScanInfo& info, const std::string& finished_at,
                       const std::string& reason, const Config& config, std::optional<bool> clock_synced) {
    storage::ScanRecord rec = record_of(info, finished_at, config);
    rec.clock_synced = clock_synced;
    rec.status = "failed";
    rec.reason = reason;
    rec.timing_json = "{}";
    db.store_scan(rec, {}, {}, {}, outbox_of(db, config, rec, {}));
}

} // namespace capwatch::app
