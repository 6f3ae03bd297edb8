#include "capwatch/storage/retention.h"

#include "capwatch/storage/atomic_dir.h"
#include "capwatch/storage/capture_set.h"
#include "capwatch/storage/crash_point.h"

#include <algorithm>
#include <cstdio>
#include <random>
#include <vector>

#include <unistd.h>

namespace capwatch::storage {
namespace fs = std::filesystem;

namespace {

struct ScanFolder {
    long long seq;
    fs::path path;
    fs::file_time_type mtime;
    std::uintmax_t bytes;
};

// Oldest (lowest scan number) first: numbers only grow, clocks may jump.
std::vector<ScanFolder> scan_folders(const fs::path& root) {
    std::vector<ScanFolder> out;
    std::error_code ec;
    for (const auto& entry : fs::directory_iterator(root, ec)) {
        const std::string name = entry.path().filename().string();
        if (!entry.is_directory(ec) || !is_scan_id(name))
            continue;
        out.push_back({std::stoll(name), entry.path(), fs::last_write_time(entry.path(), ec), folder_bytes(entry.path())});
    }
    std::sort(out.begin(), out.end(), [](const ScanFolder& a, const ScanFolder& b) { return a.seq < b.seq; });
    return out;
}

bool remove_folder(const ScanFolder& f, TierReport& r) {
    // Out of sight first, in one rename: a process killed halfway through
    // removing leaves a hidden folder (recover_staging() removes it), never
    // a scan folder with half its files.
    std::error_code ec;
    const fs::path doomed = f.path.parent_path() / ("." + f.path.filename().string() + kRemovingMark +
                                                   std::to_string(std::random_device{}()));
    fs::rename(f.path, doomed, ec);
    if (ec)
        return false;
    fs::remove_all(doomed, ec);
    ++r.removed;
    r.removed_bytes += f.bytes;
    crash_point("retention.remove");
    return true;
}

} // namespace

std::uintmax_t folder_bytes(const fs::path& dir) {
    std::uintmax_t total = 0;
    std::error_code ec;
    for (auto it = fs::recursive_directory_iterator(dir, fs::directory_options::skip_permission_denied, ec);
         !ec && it != fs::recursive_directory_iterator(); it.increment(ec)) {
        std::error_code fec;
        if (it->is_regular_file(fec)) {
            const auto n = it->file_size(fec);
            if (!fec)
                total += n;
        }
    }
    return total;
}

RetentionReport apply_retention(const std::vector<RetentionTier>& tiers, fs::file_time_type now,
                                const std::function<double()>& free_bytes, double min_free_bytes) {
    RetentionReport report;
    std::vector<std::vector<ScanFolder>> kept(tiers.size());
    for (size_t t = 0; t < tiers.size(); ++t) {
        const RetentionTier& tier = tiers[t];
        TierReport r;
        r.name = tier.name;
        std::vector<ScanFolder> folders = scan_folders(tier.root);
        std::uintmax_t total = 0;
        for (const auto& f : folders)
            total += f.bytes;
        for (size_t i = 0; i < folders.size(); ++i) {
            const ScanFolder& f = folders[i];
            // The newest stays whatever the limits: it is the one people look at.
            if (i + 1 == folders.size()) {
                kept[t].push_back(f);
                break;
            }
            const double age_s = std::chrono::duration<double>(now - f.mtime).count();
            const bool too_old = tier.max_age_s > 0 && age_s > tier.max_age_s;
            const bool over_budget = tier.max_bytes > 0 && total > tier.max_bytes;
            if ((too_old || over_budget) && remove_folder(f, r)) {
                total -= f.bytes;
                continue;
            }
            kept[t].push_back(f);
        }
        report.tiers.push_back(r);
    }
    // The floor: the oldest raw frames first, then the next tier, each tier
    // keeping its newest folder.
    if (min_free_bytes > 0 && free_bytes) {
        for (size_t t = 0; t < tiers.size() && free_bytes() < min_free_bytes; ++t)
            for (size_t i = 0; i + 1 < kept[t].size() && free_bytes() < min_free_bytes; ++i)
                if (remove_folder(kept[t][i], report.tiers[t]))
                    kept[t][i].path.clear(); // gone: not counted as kept below
        report.free_space_short = free_bytes() < min_free_bytes;
    }
    for (size_t t = 0; t < tiers.size(); ++t)
        for (const ScanFolder& f : kept[t])
            if (!f.path.empty()) {
                ++report.tiers[t].kept;
                report.tiers[t].kept_bytes += f.bytes;
            }
    return report;
}

DiskReserve::DiskReserve(fs::path file, std::uintmax_t bytes) : m_file(std::move(file)), m_bytes(bytes) {}

bool DiskReserve::held() const {
    std::error_code ec;
    return m_bytes > 0 && fs::file_size(m_file, ec) == m_bytes && !ec;
}

bool DiskReserve::ensure(double free_bytes, double min_free_bytes) {
    if (m_bytes == 0 || held())
        return m_bytes > 0;
    if (free_bytes < min_free_bytes + 2.0 * static_cast<double>(m_bytes))
        return false;
    // Written, not fallocate()d: tmpfs and some FUSE file systems refuse or
    // fake the latter, and a sparse file would reserve nothing.
    const fs::path part = m_file.string() + ".part";
    std::FILE* f = std::fopen(part.c_str(), "wb");
    if (!f)
        return false;
    const std::vector<char> zeros(1 << 16, 0);
    bool ok = true;
    for (std::uintmax_t left = m_bytes; ok && left > 0;) {
        const size_t n = static_cast<size_t>(std::min<std::uintmax_t>(left, zeros.size()));
        ok = std::fwrite(zeros.data(), 1, n, f) == n;
        left -= n;
    }
    ok = std::fflush(f) == 0 && ::fsync(::fileno(f)) == 0 && ok;
    ok = std::fclose(f) == 0 && ok;
    std::error_code ec;
    if (ok)
        fs::rename(part, m_file, ec);
    if (!ok || ec) {
        fs::remove(part, ec);
        return false;
    }
    return true;
}

bool DiskReserve::release() {
    std::error_code ec;
    return fs::remove(m_file, ec);
}

std::string RetentionReport::summary() const {
    std::string s;
    for (const TierReport& t : tiers) {
        if (t.removed == 0)
            continue;
        char b[200];
        std::snprintf(b, sizeof b, "%s%s: removed %zu scan folder(s), %.1f MB; %zu kept, %.1f MB", s.empty() ? "" : "; ",
                      t.name.c_str(), t.removed, t.removed_bytes / 1e6, t.kept, t.kept_bytes / 1e6);
        s += b;
    }
    if (free_space_short)
        s += std::string(s.empty() ? "" : "; ") + "free space still under the floor";
    return s;
}

} // namespace capwatch::storage
