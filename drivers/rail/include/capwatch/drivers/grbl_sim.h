#pragma once
// A simulated GRBL 1.1 controller on a pseudo-terminal: the peer the GRBL
// driver is tested against, and the `sim` rail backend of the demo.
//
// It runs in its own thread on the pty's master side; the driver opens the
// slave path (slave_path()) like any serial port. It speaks the subset a
// camera rail uses, as GRBL does: banner on open (DTR reset) or soft reset,
// $$ / $N=V / $# / $H / $X, G90 G21 G1 with F, G10 L2 P1, G4 P0 (ok when
// motion ends), realtime '?', '!', '~', 0x18, ALARM:2 on a soft-limit
// target, ALARM:3 on a reset during motion, locked after a power-up with
// homing on. Moves take distance / feed plus acceleration time, divided by
// `speedup`. Faults are injected through SimFaults.

#include "capwatch/drivers/serial_port.h"

#include <atomic>
#include <map>
#include <mutex>
#include <string>
#include <thread>

namespace capwatch::drivers {

struct GrblSimFaults {
    bool no_banner = false;        // a board without DTR reset: silent until a soft reset
    bool dead = false;             // answers nothing at all, not even a soft reset
    bool error_every_line = false; // error:20 to every line
    int garbage_every_n_lines = 0; // a line of noise before every n-th reply (0: never)
    int alarm_on_move = 0;         // ALARM:1 (hard limit) half way through the n-th move (1-based)
    bool alarm_every_move = false; // ... and every later one
    int hang_on_move = 0;          // stops answering at the n-th move
    int close_on_move = 0;         // closes the line half way through the n-th move (power lost)
    int hold_on_move = 0;          // a feed hold (door switch) half way through the n-th move
    double off_target_mm = 0;      // every move stops this far short (lost steps)
};

class GrblSim {
public:
    struct Options {
        char axis = 'Y';
        double travel_mm = 1000.0;     // $130+axis
        double steps_per_mm = 80.0;
        double max_rate_mm_per_min = 5000.0;
        double accel_mm_per_s2 = 200.0;
        bool homing = true;            // $22
        bool soft_limits = true;       // $20
        int status_mask = 1;           // $10: 1 = MPos, 0 = WPos
        double speedup = 1.0;          // simulated seconds per real second
        double boot_s = 0.3;           // bootloader delay before the banner (simulated)
        GrblSimFaults faults;
    };

    explicit GrblSim(Options options);
    GrblSim(const GrblSim&) = delete;
    GrblSim& operator=(const GrblSim&) = delete;
    ~GrblSim(); // stops the thread, closes the pty

    const std::string& slave_path() const { return m_slave_path; }

    // Observations for tests.
    double machine_position_mm() const;    // of the rail axis
    int moves_started() const { return m_moves.load(); }
    int resets() const { return m_resets.load(); }
    int homings() const { return m_homings.load(); }
    bool line_closed() const { return m_closed.load(); }
    std::string state_name() const;
    // Changes faults at run time (the next move sees them).
    void set_faults(const GrblSimFaults& faults);

private:
    struct Model;
    void run();

    Options m_opt;
    UniqueFd m_master;
    std::string m_slave_path;
    std::unique_ptr<Model> m_model;
    mutable std::mutex m_mutex;
    std::atomic<bool> m_quit{false};
    std::atomic<int> m_moves{0}, m_resets{0}, m_homings{0};
    std::atomic<bool> m_closed{false};
    std::thread m_thread;
};

} // namespace capwatch::drivers
