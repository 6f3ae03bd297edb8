#pragma once
// Output that appears whole or not at all: files are written into a staging
// folder beside the target and renamed into place only once all of them are
// written, so a failure (bad input found late, full disk) leaves no partial
// output behind. Before a rename the staged files and their folder are
// fsynced, and after it the parent folder, so what a power cut leaves in
// place is whole too (tests/integration/test_power_cut.cpp).

#include "capwatch/storage/errors.h"

#include <opencv2/core.hpp>

#include <filesystem>
#include <functional>
#include <string>
#include <vector>

namespace capwatch::storage {

class StagedOutput {
public:
    // `target` is the folder the files end up in (created if missing).
    explicit StagedOutput(std::filesystem::path target);
    ~StagedOutput(); // removes the staging folder unless committed
    StagedOutput(const StagedOutput&) = delete;
    StagedOutput& operator=(const StagedOutput&) = delete;

    const std::filesystem::path& staging() const { return m_staging; }
    void write_text(const std::string& name, const std::string& text);
    // PNG (lossless) or JPEG by the name's extension; throws IoError.
    void write_image(const std::string& name, const cv::Mat& image);
    // Syncs, then moves every staged file into the target (each by rename).
    void commit();

private:
    std::filesystem::path m_target;
    std::filesystem::path m_staging;
    std::vector<std::string> m_names;
};

// A folder built under a hidden name beside its final place and renamed to
// it whole by commit(); removed with its contents if never committed.
class StagedDir {
public:
    explicit StagedDir(std::filesystem::path final_path);
    ~StagedDir();
    StagedDir(const StagedDir&) = delete;
    StagedDir& operator=(const StagedDir&) = delete;

    const std::filesystem::path& path() const { return m_staging; }
    // fsyncs every file in the staging folder, and the folders themselves.
    void sync() const;
    void commit(); // syncs; throws IoError if the final folder exists or the rename fails
    // Replaces an existing final folder: the old one is moved aside, the new
    // one renamed in, then the old one removed (a reader sees old or new).
    void commit_replacing();

private:
    std::filesystem::path m_final;
    std::filesystem::path m_staging;
    bool m_committed = false;
};

// A folder being removed is first renamed ".<name>.removing-<n>".
inline constexpr const char* kRemovingMark = ".removing-";

// What a process killed mid-write (SIGKILL, a power cut) left in `parent`:
// StagedDir and StagedOutput folders never committed or cleaned up.
struct StagingRecovery {
    std::vector<std::string> completed; // staged folders moved into place
    std::vector<std::string> restored;  // previous versions moved back
    size_t removed = 0;                 // staging folders removed
    std::string summary() const;        // empty when there was nothing to do
};
// `complete(name, staged)` says whether the staged folder for final folder
// `name` holds a whole, committed result: then it is moved into place when
// that place is empty. Every other staging folder is removed; a previous
// version that commit_replacing() had moved aside goes back when its place
// is empty. A folder left half removed is removed. Call it before anything
// else writes in `parent`.
StagingRecovery recover_staging(
    const std::filesystem::path& parent,
    const std::function<bool(const std::string& name, const std::filesystem::path& staged)>& complete);

// fsync() of a file or folder; throws IoError naming it.
void sync_path(const std::filesystem::path& path);

// Plain writes that throw IoError naming the file (not synced).
void write_text_file(const std::filesystem::path& file, const std::string& text);
void write_image_file(const std::filesystem::path& file, const cv::Mat& image);

} // namespace capwatch::storage
