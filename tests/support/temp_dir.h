#pragma once
// A fresh folder under the system temp dir, removed with its contents.

#include <filesystem>
#include <random>
#include <string>

namespace capwatch::testing {

class TempDir {
public:
    explicit TempDir(const std::string& tag = "test") {
        std::random_device rd;
        m_path = std::filesystem::temp_directory_path() / ("capwatch-" + tag + "-" + std::to_string(rd()));
        std::filesystem::create_directories(m_path);
    }
    ~TempDir() {
        std::error_code ec;
        std::filesystem::remove_all(m_path, ec);
    }
    TempDir(const TempDir&) = delete;
    TempDir& operator=(const TempDir&) = delete;
    const std::filesystem::path& path() const { return m_path; }
    std::filesystem::path operator/(const std::string& name) const { return m_path / name; }

private:
    std::filesystem::path m_path;
};

} // namespace capwatch::testing
