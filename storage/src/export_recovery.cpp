// Crash recovery for StagedDir and StagedOutput (atomic_dir.h): their
// hidden names are ".<final>.partial-<n>", ".<final>.partial-<n>.old" and
// ".staging-<n>"; retention's, ".<final>.removing-<n>".
#include "capwatch/storage/atomic_dir.h"

#include <cstdio>
#include <cstring>
#include <optional>
#include <system_error>

namespace capwatch::storage {
namespace fs = std::filesystem;

namespace {

bool all_digits(const std::string& s) {
    return !s.empty() && s.find_first_not_of("0123456789") == std::string::npos;
}

struct StagedName {
    std::string final_name;
    bool previous = false; // a ".old": the version commit_replacing() moved aside
};

std::optional<StagedName> staged_name(const std::string& name) {
    if (name.size() < 2 || name[0] != '.')
        return std::nullopt;
    const size_t mark = name.rfind(".partial-");
    if (mark == std::string::npos || mark < 2)
        return std::nullopt;
    std::string tail = name.substr(mark + 9);
    StagedName out;
    if (tail.size() > 4 && tail.compare(tail.size() - 4, 4, ".old") == 0) {
        out.previous = true;
        tail.resize(tail.size() - 4);
    }
    if (!all_digits(tail))
        return std::nullopt;
    out.final_name = name.substr(1, mark - 1);
    return out;
}

} // namespace

StagingRecovery recover_staging(const fs::path& parent,
                                const std::function<bool(const std::string&, const fs::path&)>& complete) {
    StagingRecovery r;
    std::error_code ec;
    std::vector<std::pair<fs::path, StagedName>> previous;
    for (const auto& entry : fs::directory_iterator(parent, ec)) {
        const std::string name = entry.path().filename().string();
        const size_t removing = name.rfind(kRemovingMark);
        const bool half_removed = name[0] == '.' && removing != std::string::npos && removing > 1 &&
                                  all_digits(name.substr(removing + std::strlen(kRemovingMark)));
        if (half_removed || (name.rfind(".staging-", 0) == 0 && all_digits(name.substr(9)))) {
            fs::remove_all(entry.path(), ec);
            ++r.removed;
            continue;
        }
        const auto staged = staged_name(name);
        if (!staged)
            continue;
        if (staged->previous) {
            previous.emplace_back(entry.path(), *staged);
            continue;
        }
        const fs::path final_path = parent / staged->final_name;
        if (!fs::exists(final_path, ec) && complete && complete(staged->final_name, entry.path())) {
            fs::rename(entry.path(), final_path, ec);
            if (!ec) {
                r.completed.push_back(staged->final_name);
                continue;
            }
        }
        fs::remove_all(entry.path(), ec);
        ++r.removed;
    }
    // After the staged ones: a completed folder takes its place first.
    for (const auto& [path, staged] : previous) {
        const fs::path final_path = parent / staged.final_name;
        if (!fs::exists(final_path, ec)) {
            fs::rename(path, final_path, ec);
            if (!ec) {
                r.restored.push_back(staged.final_name);
                continue;
            }
        }
        fs::remove_all(path, ec);
        ++r.removed;
    }
    if (!r.completed.empty() || !r.restored.empty()) {
        try {
            sync_path(parent); // the renames above, on disk before anything new is written
        } catch (const IoError&) {
            // Not fatal: a power cut now repeats this same recovery at the next start.
        }
    }
    return r;
}

std::string StagingRecovery::summary() const {
    if (completed.empty() && restored.empty() && removed == 0)
        return {};
    auto names = [](const std::vector<std::string>& v) {
        std::string s;
        for (const auto& n : v)
            s += (s.empty() ? "" : ", ") + n;
        return s;
    };
    std::string s;
    if (!completed.empty())
        s += "completed " + names(completed);
    if (!restored.empty())
        s += std::string(s.empty() ? "" : "; ") + "put back " + names(restored);
    if (removed)
        s += std::string(s.empty() ? "" : "; ") + "removed " + std::to_string(removed) + " unfinished";
    return s;
}

} // namespace capwatch::storage
