#include "capwatch/drivers/grbl_protocol.h"

#include <charconv>
#include <cstdlib>

namespace capwatch::drivers::grbl {

const char* to_string(MachineState s) {
    switch (s) {
    case MachineState::Idle: return "Idle";
    case MachineState::Run: return "Run";
    case MachineState::Hold: return "Hold";
    case MachineState::Jog: return "Jog";
    case MachineState::Alarm: return "Alarm";
    case MachineState::Door: return "Door";
    case MachineState::Check: return "Check";
    case MachineState::Home: return "Home";
    case MachineState::Sleep: return "Sleep";
    case MachineState::Unknown: break;
    }
    return "Unknown";
}

namespace {

bool starts_with(std::string_view s, std::string_view p) { return s.substr(0, p.size()) == p; }

std::optional<double> number_of(std::string_view s) {
    if (s.empty())
        return std::nullopt;
    // from_chars for double is in GCC 11's libstdc++; it takes no leading '+'.
    double v = 0;
    const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
    if (ec != std::errc() || end != s.data() + s.size())
        return std::nullopt;
    return v;
}

std::optional<int> int_of(std::string_view s) {
    int v = 0;
    const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
    if (s.empty() || ec != std::errc() || end != s.data() + s.size())
        return std::nullopt;
    return v;
}

// "a,b,c" into up to `n` numbers; nullopt unless exactly n (or at least
// `min_n`: a 4-axis build sends more, 2-axis fewer).
std::optional<std::vector<double>> numbers_of(std::string_view s, size_t min_n) {
    std::vector<double> out;
    while (true) {
        const size_t comma = s.find(',');
        const auto v = number_of(s.substr(0, comma));
        if (!v)
            return std::nullopt;
        out.push_back(*v);
        if (comma == std::string_view::npos)
            break;
        s.remove_prefix(comma + 1);
    }
    if (out.size() < min_n)
        return std::nullopt;
    return out;
}

} // namespace

std::optional<Vec3> parse_vec3(std::string_view s) {
    const auto v = numbers_of(s, 1);
    if (!v)
        return std::nullopt;
    Vec3 p;
    p.x = (*v)[0];
    p.y = v->size() > 1 ? (*v)[1] : 0.0;
    p.z = v->size() > 2 ? (*v)[2] : 0.0;
    return p;
}

namespace {

MachineState state_of(std::string_view s) {
    static constexpr std::pair<std::string_view, MachineState> kStates[] = {
        {"Idle", MachineState::Idle}, {"Run", MachineState::Run},     {"Hold", MachineState::Hold},
        {"Jog", MachineState::Jog},   {"Alarm", MachineState::Alarm}, {"Door", MachineState::Door},
        {"Check", MachineState::Check}, {"Home", MachineState::Home}, {"Sleep", MachineState::Sleep},
    };
    for (const auto& [name, state] : kStates)
        if (s == name)
            return state;
    return MachineState::Unknown;
}

} // namespace

std::optional<StatusReport> parse_status(std::string_view r) {
    StatusReport st;
    bool first = true;
    while (!r.empty() || first) {
        const size_t bar = r.find('|');
        const std::string_view field = r.substr(0, bar);
        r = bar == std::string_view::npos ? std::string_view{} : r.substr(bar + 1);
        if (first) {
            first = false;
            const size_t colon = field.find(':');
            st.state = state_of(field.substr(0, colon));
            if (st.state == MachineState::Unknown)
                return std::nullopt;
            if (colon != std::string_view::npos) {
                const auto sub = int_of(field.substr(colon + 1));
                if (!sub)
                    return std::nullopt;
                st.substate = *sub;
            }
            continue;
        }
        const size_t colon = field.find(':');
        if (colon == std::string_view::npos)
            return std::nullopt;
        const std::string_view key = field.substr(0, colon), value = field.substr(colon + 1);
        if (key == "MPos" || key == "WPos" || key == "WCO") {
            const auto v = parse_vec3(value);
            if (!v)
                return std::nullopt;
            (key == "MPos" ? st.mpos : key == "WPos" ? st.wpos : st.wco) = *v;
        } else if (key == "Bf") {
            const auto v = numbers_of(value, 2);
            if (!v)
                return std::nullopt;
            st.planner_free = static_cast<int>((*v)[0]);
            st.rx_free = static_cast<int>((*v)[1]);
        } else if (key == "FS" || key == "F") {
            const auto v = numbers_of(value, 1);
            if (!v)
                return std::nullopt;
            st.feed = (*v)[0];
        } else if (key == "Ov") {
            const auto v = numbers_of(value, 3);
            if (!v)
                return std::nullopt;
            st.overrides = std::array<int, 3>{static_cast<int>((*v)[0]), static_cast<int>((*v)[1]),
                                              static_cast<int>((*v)[2])};
        } else if (key == "Pn") {
            st.pins = std::string(value);
        }
        // Ln:, A: and fields of later versions are skipped: GRBL may add
        // fields, and a reader that refused them would break on an update.
    }
    if (!st.mpos && !st.wpos)
        return std::nullopt; // every real report carries a position
    return st;
}

Reply parse_line(std::string_view line) {
    Reply r;
    r.text = std::string(line);
    if (line == "ok") {
        r.kind = Reply::Kind::Ok;
    } else if (starts_with(line, "error:")) {
        if (const auto c = int_of(line.substr(6))) {
            r.kind = Reply::Kind::Error;
            r.code = *c;
        }
    } else if (starts_with(line, "ALARM:")) {
        if (const auto c = int_of(line.substr(6))) {
            r.kind = Reply::Kind::Alarm;
            r.code = *c;
        }
    } else if (line.size() >= 2 && line.front() == '<' && line.back() == '>') {
        if (auto st = parse_status(line.substr(1, line.size() - 2))) {
            r.kind = Reply::Kind::Status;
            r.status = *st;
        }
    } else if (starts_with(line, "Grbl ")) {
        const std::string_view rest = line.substr(5);
        const size_t space = rest.find(' ');
        r.kind = Reply::Kind::Banner;
        r.text = std::string(rest.substr(0, space));
    } else if (line.size() >= 2 && line.front() == '[' && line.back() == ']') {
        r.kind = Reply::Kind::Message;
        r.text = std::string(line.substr(1, line.size() - 2));
    } else if (starts_with(line, "$") && line.find('=') != std::string_view::npos) {
        const size_t eq = line.find('=');
        const auto n = int_of(line.substr(1, eq - 1));
        const auto v = number_of(line.substr(eq + 1));
        if (n && v) {
            r.kind = Reply::Kind::Setting;
            r.code = *n;
            r.value = *v;
        }
    }
    return r;
}

void LineSplitter::feed(std::string_view bytes) {
    if (m_next == m_lines.size()) {
        m_lines.clear();
        m_next = 0;
    }
    for (const char c : bytes) {
        if (c == '\n' || c == '\r') {
            if (m_overlong)
                m_lines.emplace_back("<overlong line>");
            else if (!m_partial.empty())
                m_lines.push_back(m_partial);
            m_partial.clear();
            m_overlong = false;
            continue;
        }
        if (m_overlong)
            continue;
        if (m_partial.size() >= kMaxLineBytes) {
            m_overlong = true;
            m_partial.clear();
            continue;
        }
        m_partial.push_back(c);
    }
}

std::optional<std::string> LineSplitter::next() {
    if (m_next >= m_lines.size())
        return std::nullopt;
    return std::move(m_lines[m_next++]);
}

void LineSplitter::clear() {
    m_partial.clear();
    m_overlong = false;
    m_lines.clear();
    m_next = 0;
}

const char* error_text(int code) {
    switch (code) {
    case 1: return "expected a command letter";
    case 2: return "bad number format";
    case 3: return "unrecognised $ statement";
    case 4: return "negative value";
    case 5: return "homing is not enabled in the settings ($22)";
    case 6: return "step pulse shorter than 3 us";
    case 7: return "EEPROM read failed; defaults restored";
    case 8: return "$ command needs the machine idle";
    case 9: return "G-code locked out during an alarm or jog";
    case 10: return "soft limits need homing enabled";
    case 11: return "line too long for the receive buffer";
    case 12: return "step rate too high for this setting";
    case 13: return "safety door open";
    case 14: return "build info or startup line too long";
    case 15: return "jog target past the machine travel";
    case 16: return "invalid jog command";
    case 17: return "laser mode needs PWM output";
    case 20: return "unsupported or invalid G-code command";
    case 21: return "two commands of one modal group on a line";
    case 22: return "feed rate not set";
    case 23: return "command needs an integer value";
    case 24: return "two commands on a line need axis words";
    case 25: return "a word repeated on a line";
    case 26: return "no axis words where the command needs them";
    case 27: return "invalid line number";
    case 28: return "a required value word is missing";
    case 29: return "G59.x work coordinate systems are not supported";
    case 30: return "G53 works only with G0 and G1";
    case 31: return "axis words the command does not use";
    case 32: return "arc without an axis word in its plane";
    case 33: return "invalid motion target";
    case 34: return "invalid arc radius";
    case 35: return "arc without an offset word in its plane";
    case 36: return "unused value words";
    case 37: return "tool length offset not on the configured axis";
    case 38: return "tool number above the maximum";
    default: return "unknown error";
    }
}

std::string describe_error(int code) { return "error:" + std::to_string(code) + " (" + error_text(code) + ")"; }
std::string describe_alarm(int code) { return "ALARM:" + std::to_string(code) + " (" + alarm_text(code) + ")"; }

const char* alarm_text(int code) {
    switch (code) {
    case 1: return "hard limit triggered; position lost, re-home";
    case 2: return "soft limit: the target is past the machine travel; position kept";
    case 3: return "reset while moving; position lost, re-home";
    case 4: return "probe not in its expected initial state";
    case 5: return "probe did not make contact";
    case 6: return "homing failed: the cycle was reset";
    case 7: return "homing failed: safety door opened";
    case 8: return "homing failed: pull-off did not clear the limit switch";
    case 9: return "homing failed: no limit switch within the search distance";
    default: return "unknown alarm";
    }
}

} // namespace capwatch::drivers::grbl
