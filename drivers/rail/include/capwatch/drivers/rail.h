#pragma once
// The camera rail: one linear axis in rail millimetres, 0..travel_mm, as
// the rest of capwatch sees it. Backends: `grbl` (a stepper on an Arduino
// running stock GRBL 1.1, over USB serial) and `sim` (the same GRBL driver
// talking to a simulated GRBL on a pseudo-terminal, so the demo runs the
// real protocol code). Chosen by name through make_rail().

#include <functional>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace capwatch::drivers {

class RailError : public std::runtime_error {
public:
    enum class Kind {
        Refused,      // a target outside the travel: nothing was sent
        Timeout,      // the controller did not answer or finish in time
        Alarm,        // the controller raised ALARM:N
        Rejected,     // the controller answered error:N
        OffTarget,    // it stopped, but not where it was sent
        Disconnected, // the line hung up (unplugged, powered off)
        Protocol,     // no banner, garbage
    };
    RailError(Kind kind, const std::string& what) : std::runtime_error(what), m_kind(kind) {}
    Kind kind() const { return m_kind; }

private:
    Kind m_kind;
};

struct RailStatus {
    std::string state;        // GRBL's machine state: Idle, Run, Alarm, ...
    double position_mm = 0;   // rail mm
    bool homed = false;
};

struct RailOptions {
    std::string port;                 // grbl: tty path ("auto": found by USB id)
    std::string usb_id;               // port auto: "VID:PID[:SERIAL]"; empty = any Arduino/USB-serial
    int baud = 115200;
    char axis = 'Y';                  // the GRBL axis the rail's stepper is wired to
    double travel_mm = 1000.0;        // usable travel; targets outside [0, travel] are refused
    double feed_mm_per_min = 3000.0;
    double accel_mm_per_s2 = 200.0;   // for move timeouts (GRBL's $12x is checked against it)
    double steps_per_mm = 80.0;       // expected $10x
    bool homing = true;               // $H at init and at the start of a scan
    bool home_at_max = false;         // the homing switch sits at rail travel_mm (else at 0)
    bool allow_unlock = false;        // $X after an alarm that keeps the position (soft limit)
    bool write_settings = false;      // write the expected $ settings when they differ
    double position_tolerance_mm = 0.05;
    double park_mm = 0.0;             // where the rail waits between scans
    double banner_timeout_s = 3.0;    // after opening or a soft reset
    double reply_timeout_s = 2.0;     // for the ok of a line that does not move
    double status_poll_s = 0.05;      // '?' while a move runs (GRBL advises <= 5 Hz for GUIs; a
                                      //   rail waiting for one move can ask more often)
    double homing_timeout_s = 60.0;
    double sim_speedup = 1.0;         // sim: simulated seconds per real second
    int sim_garbage_every_n_lines = 0; // sim fault: a line of noise before every n-th reply (0: never)
    int sim_alarm_on_move = 0;        // sim fault: ALARM:1 half way through the n-th move (0: never)
};

// A message for the log: what the controller said that an operator should see.
using RailLog = std::function<void(const std::string& line)>;

class Rail {
public:
    virtual ~Rail() = default;
    // Connects and checks the controller; `ready` also homes (when
    // configured) or unlocks (when allowed), so moves can follow. Without
    // it the controller is only inspected: nothing moves or unlocks.
    virtual void init(bool ready = true) = 0;
    virtual void home() = 0;
    // Absolute move; returns once stopped at the target within tolerance.
    virtual void move_to(double rail_mm) = 0;
    virtual RailStatus status() = 0;
    // Stops motion at once (feed hold, then reset): safe on every path, never throws.
    virtual void stop() noexcept = 0;
    virtual std::string describe() const = 0;
    // Settings that differ from the options, found at init (for the log).
    virtual std::vector<std::string> warnings() const = 0;
};

// The backends by name. Unknown names throw std::invalid_argument listing the known ones.
std::unique_ptr<Rail> make_rail(const std::string& backend, const RailOptions& options, RailLog log = {});
std::vector<std::string> rail_backends();

} // namespace capwatch::drivers
