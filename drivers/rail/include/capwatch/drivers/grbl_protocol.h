#pragma once
// GRBL 1.1's serial protocol, pure: bytes in, lines and parsed replies out.
// No I/O and no clock, so every quirk is unit-tested with real GRBL lines.
//
// What GRBL sends (github.com/gnea/grbl/wiki, "Grbl v1.1 Interface"):
//   ok | error:N | ALARM:N                  replies and alarms
//   <Idle|MPos:0.000,0.000,0.000|FS:0,0|WCO:0.000,0.000,0.000>   status reports
//   Grbl 1.1h ['$' for help]                the banner after a reset
//   [MSG:...] [GC:...] [HLP:...] [G54:...] [VER:...] [OPT:...] [echo:...]
//   $N=V                                    a setting, in reply to $$
// Lines end in "\r\n"; a line longer than GRBL ever sends is garbage.

#include <array>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace capwatch::drivers::grbl {

// GRBL's receive buffer: a line, with its newline, never exceeds this.
inline constexpr size_t kRxBufferBytes = 128;
// Longer lines from GRBL are noise on the line (its longest is ~90 bytes).
inline constexpr size_t kMaxLineBytes = 255;

// Realtime commands: single bytes GRBL acts on at once, outside any line.
inline constexpr char kStatusQuery = '?';
inline constexpr char kFeedHold = '!';
inline constexpr char kCycleStart = '~';
inline constexpr char kSoftReset = 0x18;

enum class MachineState { Idle, Run, Hold, Jog, Alarm, Door, Check, Home, Sleep, Unknown };
const char* to_string(MachineState s);

struct Vec3 {
    double x = 0, y = 0, z = 0;
    double axis(char a) const { return a == 'X' ? x : a == 'Y' ? y : z; }
};

struct StatusReport {
    MachineState state = MachineState::Unknown;
    int substate = -1;                    // Hold:0/1, Door:0..3; -1 when not sent
    std::optional<Vec3> mpos, wpos, wco;  // $10 decides MPos or WPos; WCO now and then
    std::optional<int> planner_free, rx_free;   // Bf:
    std::optional<double> feed;                 // FS: or F:, mm/min
    std::optional<std::array<int, 3>> overrides; // Ov: feed, rapid, spindle %
    std::string pins;                           // Pn:, e.g. "XYZPDHRS"
};

struct Reply {
    enum class Kind {
        Ok,        // ok
        Error,     // error:N           code
        Alarm,     // ALARM:N           code
        Status,    // <...>             status
        Banner,    // Grbl 1.1h [...]   text = version ("1.1h")
        Message,   // [MSG:...] etc.    text = inside the brackets
        Setting,   // $N=V              code = N, value = V
        Garbage,   // anything else     text = the line
    };
    Kind kind = Kind::Garbage;
    int code = 0;
    double value = 0;
    std::string text;
    StatusReport status;
};

// Parses one line (without its terminator).
Reply parse_line(std::string_view line);
// Parses the inside of a status report "<...>"; nullopt when malformed.
std::optional<StatusReport> parse_status(std::string_view report);
// Parses "x,y,z" (or fewer or more axes) as in MPos: and [G54:...].
std::optional<Vec3> parse_vec3(std::string_view text);

// Splits a byte stream into lines at '\n' or '\r' (either, any mix), drops
// empty lines, and cuts a line that runs past kMaxLineBytes into a garbage
// marker so a noisy line cannot grow memory without bound.
class LineSplitter {
public:
    // Appends `bytes`; complete lines are then available from next().
    void feed(std::string_view bytes);
    std::optional<std::string> next();
    size_t pending_bytes() const { return m_partial.size(); }
    void clear();

private:
    std::string m_partial;
    bool m_overlong = false;
    std::vector<std::string> m_lines;
    size_t m_next = 0;
};

// GRBL 1.1's texts for error:N and ALARM:N (from its documentation);
// "unknown" for codes it does not define.
const char* error_text(int code);
const char* alarm_text(int code);
// "error:20 (unsupported or invalid G-code command)", "ALARM:2 (soft limit: ...)".
std::string describe_error(int code);
std::string describe_alarm(int code);

} // namespace capwatch::drivers::grbl
