#pragma once
// Retention of the files beside the growth database, per tier: scan folders
// (named by scan id) under a tier's root go when older than the tier's age
// limit, then oldest first while the tier is over its byte budget. When the
// disk's free space is under the floor, more go, raw frames before exports,
// oldest first. The newest folder of each tier always stays (the page shows
// it; a picker may be using it). The database
// itself is never touched: a scan's row and observations outlive its files.

#include <cstdint>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

namespace capwatch::storage {

struct RetentionTier {
    std::string name;                // for the log: "raw frames", "exports"
    std::filesystem::path root;      // holds <scan_id>/ folders
    double max_age_s = 0;            // 0: no age limit
    std::uintmax_t max_bytes = 0;    // 0: no budget
};

struct TierReport {
    std::string name;
    size_t removed = 0, kept = 0;           // scan folders
    std::uintmax_t removed_bytes = 0, kept_bytes = 0;
};

struct RetentionReport {
    std::vector<TierReport> tiers;          // in the order given
    bool free_space_short = false;          // still under the floor after all it may remove
    std::string summary() const;            // one log line; empty when nothing was removed
};

// Space held back on the disk of the database (a file of zeros), so that
// when the disk fills the row that says so can still be written: release()
// frees it just before that write, and ensure() takes it again once free
// space allows. A reserve of 0 bytes holds nothing.
class DiskReserve {
public:
    DiskReserve(std::filesystem::path file, std::uintmax_t bytes);
    // Creates the file when it is missing and `free_bytes` leaves the reserve
    // with room to spare beyond `min_free_bytes`; true when held.
    bool ensure(double free_bytes, double min_free_bytes);
    // Removes the file; true when there was one to remove.
    bool release();
    bool held() const;
    std::uintmax_t bytes() const { return m_bytes; }

private:
    std::filesystem::path m_file;
    std::uintmax_t m_bytes;
};

// `tiers` in the order free space is reclaimed (raw frames first).
// `free_bytes` reads the free space now (it is read again after each
// removal); `min_free_bytes` 0 turns the floor off. Folders that are not
// scan ids (staging folders being written, anything a person put there)
// are left alone. Times are the folders' modification times against `now`.
RetentionReport apply_retention(const std::vector<RetentionTier>& tiers,
                                std::filesystem::file_time_type now,
                                const std::function<double()>& free_bytes, double min_free_bytes);

// Bytes of the regular files under `dir`, recursively.
std::uintmax_t folder_bytes(const std::filesystem::path& dir);

} // namespace capwatch::storage
