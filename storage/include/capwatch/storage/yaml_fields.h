#pragma once
// Reading a YAML mapping field by field with errors that name the file, the
// line and the key path, and say what was expected:
//
//     config/sim.yaml:12:5: stitch.strip_px: expected an integer in [8, 360], got 'wide'
//
// Used for the capture format and, by the daemon, for config files.

#include "capwatch/storage/errors.h"

#include <yaml-cpp/yaml.h>

#include <filesystem>
#include <optional>
#include <set>
#include <string>
#include <vector>

namespace capwatch::storage {

// The whole file as text; throws FormatError naming it if it cannot be read.
std::string read_text_file(const std::filesystem::path& file);

class YamlMap {
public:
    // Parses a file whose top level must be a mapping.
    static YamlMap load_file(const std::filesystem::path& file);
    static YamlMap parse(const std::string& text, const std::string& source_name);

    YamlMap(YAML::Node node, std::string source, std::string path);

    const std::string& source() const { return m_source; }
    const std::string& path() const { return m_path; }
    bool has(const std::string& key) const;
    bool is_map(const std::string& key) const; // present, and a mapping

    double number(const std::string& key, double min, double max) const;
    double number(const std::string& key, double min, double max, double fallback) const;
    int integer(const std::string& key, int min, int max) const;
    int integer(const std::string& key, int min, int max, int fallback) const;
    std::string string(const std::string& key) const;
    std::string string(const std::string& key, const std::string& fallback) const;
    bool boolean(const std::string& key, bool fallback) const;
    std::string choice(const std::string& key, const std::vector<std::string>& allowed,
                       const std::optional<std::string>& fallback = std::nullopt) const;
    YamlMap map(const std::string& key) const;
    std::optional<YamlMap> optional_map(const std::string& key) const;
    std::vector<YamlMap> list_of_maps(const std::string& key) const;
    std::vector<int> integer_list(const std::string& key, int min, int max) const;

    // Call after reading every known field: any other key is an error.
    void reject_unknown_keys() const;
    [[noreturn]] void fail(const std::string& key, const std::string& message) const;

private:
    YAML::Node child(const std::string& key, bool required) const;
    std::string where(const YAML::Node& node) const;
    std::string key_path(const std::string& key) const;
    [[noreturn]] void fail_at(const YAML::Node& node, const std::string& key, const std::string& message) const;

    YAML::Node m_node;
    std::string m_source;
    std::string m_path;
    mutable std::set<std::string> m_read;
};

} // namespace capwatch::storage
