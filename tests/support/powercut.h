#pragma once
// A power cut, modelled in user space for the tests (the shim is
// tests/shims/unsynced_loss.cpp, preloaded into the process under test).
//
// What it models: a file's data reaches the disk only when the process
// fsyncs it. After the process is killed, cut() puts every file under the
// root back to its content at its last fsync; a file never fsynced keeps a
// random page-aligned prefix of what was written (none of it, or some pages
// the kernel happened to write back).
//
// What it does not model: lost metadata (a create, rename or removal that
// the directory's journal had not committed: those always survive here),
// torn sectors inside one page, writes reordered within one fsync interval,
// O_SYNC/O_DSYNC and mmap writes (capwatch and SQLite, as configured, use
// neither for data that must last), and the drive's own cache lying about
// a flush.
#include <algorithm>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <system_error>
#include <utility>
#include <vector>

#include <sys/stat.h>

namespace capwatch::testing {

class PowerCut {
public:
    struct Loss {
        int rolled_back = 0; // files put back to their last fsync
        int cut_short = 0;   // never-synced files left with a prefix
        uintmax_t bytes_lost = 0;
    };

    PowerCut(std::filesystem::path root, std::filesystem::path shadow)
        : m_root(std::move(root)), m_shadow(std::move(shadow)) {
        std::filesystem::create_directories(m_root);
        settle();
    }

    // For the process under test; `shim` is the shim's shared object.
    std::vector<std::pair<std::string, std::string>> env(const std::string& shim) const {
        return {{"LD_PRELOAD", shim},
                {"CAPWATCH_POWERCUT_ROOT", m_root.string()},
                {"CAPWATCH_POWERCUT_SHADOW", m_shadow.string()},
                // A sanitizer build: its runtime need not come first.
                {"ASAN_OPTIONS", "verify_asan_link_order=0"}};
    }

    // What is on disk now is the durable state the next run starts from:
    // call it before each start, after anything outside the shim (the
    // test's own checks) has touched the files.
    void settle() {
        namespace fs = std::filesystem;
        fs::remove_all(m_shadow);
        fs::create_directories(m_shadow);
        for (const auto& e : fs::recursive_directory_iterator(m_root)) {
            struct stat st {};
            if (e.is_regular_file() && !e.is_symlink() && ::stat(e.path().c_str(), &st) == 0)
                fs::copy_file(e.path(), m_shadow / std::to_string(st.st_ino));
        }
    }

    // Call after the process is dead.
    Loss cut(std::mt19937& rng) {
        namespace fs = std::filesystem;
        Loss loss;
        for (const auto& e : fs::recursive_directory_iterator(m_root)) {
            if (!e.is_regular_file() || e.is_symlink())
                continue;
            struct stat st {};
            if (::stat(e.path().c_str(), &st) != 0)
                continue;
            const uintmax_t size = static_cast<uintmax_t>(st.st_size);
            const fs::path copy = m_shadow / std::to_string(st.st_ino);
            if (fs::exists(copy)) {
                const std::string now = slurp(e.path());
                const std::string durable = slurp(copy);
                if (now != durable) {
                    const size_t common = static_cast<size_t>(
                        std::mismatch(now.begin(), now.begin() + std::min(now.size(), durable.size()), durable.begin())
                            .first -
                        now.begin());
                    loss.bytes_lost += now.size() - common;
                    overwrite(e.path(), durable);
                    ++loss.rolled_back;
                }
                continue;
            }
            // Never synced: none of it (half the time), or whole pages of it.
            const uintmax_t pages = size / 4096;
            uintmax_t keep = 0;
            if (pages > 0 && std::uniform_int_distribution<int>(0, 1)(rng) == 1)
                keep = 4096 * std::uniform_int_distribution<uintmax_t>(0, pages - 1)(rng);
            if (keep < size) {
                fs::resize_file(e.path(), keep);
                loss.bytes_lost += size - keep;
                ++loss.cut_short;
            }
        }
        return loss;
    }

private:

    static std::string slurp(const std::filesystem::path& p) {
        std::ifstream in(p, std::ios::binary);
        return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
    }
    // In place, so the inode stays the same.
    static void overwrite(const std::filesystem::path& file, const std::string& bytes) {
        std::ofstream out(file, std::ios::binary | std::ios::trunc);
        out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    }

    std::filesystem::path m_root;
    std::filesystem::path m_shadow;
};

} // namespace capwatch::testing
