#include "capwatch/storage/yaml_fields.h"

#include <cmath>
#include <fstream>
#include <sstream>

namespace capwatch::storage {
namespace {

std::string shown(const YAML::Node& node) {
    if (node.IsScalar())
        return "'" + node.Scalar() + "'";
    if (node.IsSequence())
        return "a list";
    if (node.IsMap())
        return "a mapping";
    return "nothing";
}

std::string range_text(double min, double max) {
    std::ostringstream o;
    o << "[" << min << ", " << max << "]";
    return o.str();
}

} // namespace

YamlMap::YamlMap(YAML::Node node, std::string source, std::string path)
    : m_node(std::move(node)), m_source(std::move(source)), m_path(std::move(path)) {}

std::string read_text_file(const std::filesystem::path& file) {
    std::error_code ec;
    if (std::filesystem::is_directory(file, ec))
        throw FormatError(file.string() + ": is a folder, not a file");
    std::ifstream in(file, std::ios::binary);
    if (!in)
        throw FormatError(file.string() + ": cannot be read");
    std::stringstream text;
    text << in.rdbuf();
    if (in.bad())
        throw FormatError(file.string() + ": read error");
    return text.str();
}

YamlMap YamlMap::load_file(const std::filesystem::path& file) { return parse(read_text_file(file), file.string()); }

YamlMap YamlMap::parse(const std::string& text, const std::string& source_name) {
    YAML::Node root;
    try {
        root = YAML::Load(text);
    } catch (const YAML::Exception& e) {
        throw FormatError(source_name + ":" + std::to_string(e.mark.line + 1) + ":" +
                          std::to_string(e.mark.column + 1) + ": not valid YAML: " + e.msg);
    }
    if (!root.IsMap())
        throw FormatError(source_name + ": the top level must be a mapping of keys to values");
    return YamlMap(root, source_name, "");
}

bool YamlMap::has(const std::string& key) const {
    const YAML::Node n = m_node[key];
    return n.IsDefined() && !n.IsNull();
}

bool YamlMap::is_map(const std::string& key) const { return has(key) && m_node[key].IsMap(); }

std::string YamlMap::where(const YAML::Node& node) const {
    const YAML::Mark mark = node.Mark();
    if (mark.line < 0)
        return m_source;
    return m_source + ":" + std::to_string(mark.line + 1) + ":" + std::to_string(mark.column + 1);
}

std::string YamlMap::key_path(const std::string& key) const { return m_path.empty() ? key : m_path + "." + key; }

void YamlMap::fail_at(const YAML::Node& node, const std::string& key, const std::string& message) const {
    throw FormatError(where(node) + ": " + key_path(key) + ": " + message);
}

void YamlMap::fail(const std::string& key, const std::string& message) const {
    const YAML::Node n = m_node[key];
    fail_at(n.IsDefined() ? n : m_node, key, message);
}

YAML::Node YamlMap::child(const std::string& key, bool required) const {
    m_read.insert(key);
    const YAML::Node n = m_node[key];
    if ((!n.IsDefined() || n.IsNull()) && required)
        fail_at(m_node, key, "missing (required)");
    return n;
}

double YamlMap::number(const std::string& key, double min, double max) const {
    const YAML::Node n = child(key, true);
    double v = 0;
    if (!n.IsScalar() || !YAML::convert<double>::decode(n, v) || !std::isfinite(v))
        fail_at(n, key, "expected a number in " + range_text(min, max) + ", got " + shown(n));
    if (v < min || v > max)
        fail_at(n, key, "expected a number in " + range_text(min, max) + ", got " + shown(n));
    return v;
}

double YamlMap::number(const std::string& key, double min, double max, double fallback) const {
    if (!has(key)) {
        m_read.insert(key);
        return fallback;
    }
    return number(key, min, max);
}

int YamlMap::integer(const std::string& key, int min, int max) const {
    const YAML::Node n = child(key, true);
    long long v = 0;
    if (!n.IsScalar() || !YAML::convert<long long>::decode(n, v) || v < min || v > max)
        fail_at(n, key, "expected an integer in " + range_text(min, max) + ", got " + shown(n));
    return static_cast<int>(v);
}

int YamlMap::integer(const std::string& key, int min, int max, int fallback) const {
    if (!has(key)) {
        m_read.insert(key);
        return fallback;
    }
    return integer(key, min, max);
}

std::string YamlMap::string(const std::string& key) const {
    const YAML::Node n = child(key, true);
    if (!n.IsScalar())
        fail_at(n, key, "expected a string, got " + shown(n));
    return n.Scalar();
}

std::string YamlMap::string(const std::string& key, const std::string& fallback) const {
    if (!has(key)) {
        m_read.insert(key);
        return fallback;
    }
    return string(key);
}

bool YamlMap::boolean(const std::string& key, bool fallback) const {
    if (!has(key)) {
        m_read.insert(key);
        return fallback;
    }
    const YAML::Node n = child(key, true);
    bool v = false;
    if (!n.IsScalar() || !YAML::convert<bool>::decode(n, v))
        fail_at(n, key, "expected true or false, got " + shown(n));
    return v;
}

std::string YamlMap::choice(const std::string& key, const std::vector<std::string>& allowed,
                            const std::optional<std::string>& fallback) const {
    std::string options;
    for (const auto& a : allowed)
        options += (options.empty() ? "" : ", ") + a;
    if (!has(key) && fallback) {
        m_read.insert(key);
        return *fallback;
    }
    const YAML::Node n = child(key, true);
    if (n.IsScalar())
        for (const auto& a : allowed)
            if (n.Scalar() == a)
                return a;
    fail_at(n, key, "expected one of " + options + ", got " + shown(n));
}

YamlMap YamlMap::map(const std::string& key) const {
    const YAML::Node n = child(key, true);
    if (!n.IsMap())
        fail_at(n, key, "expected a mapping, got " + shown(n));
    return YamlMap(n, m_source, key_path(key));
}

std::optional<YamlMap> YamlMap::optional_map(const std::string& key) const {
    if (!has(key)) {
        m_read.insert(key);
        return std::nullopt;
    }
    return map(key);
}

std::vector<YamlMap> YamlMap::list_of_maps(const std::string& key) const {
    const YAML::Node n = child(key, true);
    if (!n.IsSequence())
        fail_at(n, key, "expected a list, got " + shown(n));
    std::vector<YamlMap> out;
    for (size_t i = 0; i < n.size(); ++i) {
        const YAML::Node item = n[i];
        const std::string item_path = key_path(key) + "[" + std::to_string(i) + "]";
        if (!item.IsMap())
            throw FormatError(where(item) + ": " + item_path + ": expected a mapping, got " + shown(item));
        out.emplace_back(item, m_source, item_path);
    }
    return out;
}

std::vector<int> YamlMap::integer_list(const std::string& key, int min, int max) const {
    const YAML::Node n = child(key, true);
    if (!n.IsSequence())
        fail_at(n, key, "expected a list of integers, got " + shown(n));
    std::vector<int> out;
    for (size_t i = 0; i < n.size(); ++i) {
        long long v = 0;
        if (!n[i].IsScalar() || !YAML::convert<long long>::decode(n[i], v) || v < min || v > max)
            throw FormatError(where(n[i]) + ": " + key_path(key) + "[" + std::to_string(i) +
                              "]: expected an integer in " + range_text(min, max) + ", got " + shown(n[i]));
        out.push_back(static_cast<int>(v));
    }
    return out;
}

void YamlMap::reject_unknown_keys() const {
    std::string known;
    for (const auto& k : m_read)
        known += (known.empty() ? "" : ", ") + k;
    for (const auto& kv : m_node) {
        const std::string k = kv.first.Scalar();
        if (!m_read.count(k))
            throw FormatError(where(kv.first) + ": " + key_path(k) + ": unknown key (known here: " + known + ")");
    }
}

} // namespace capwatch::storage
