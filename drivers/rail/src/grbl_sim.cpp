#include "capwatch/drivers/grbl_sim.h"

#include "capwatch/drivers/grbl_protocol.h"

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cstdlib>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <deque>
#include <optional>
#include <vector>

#include <fcntl.h>
#include <poll.h>
#include <termios.h>
#include <unistd.h>

namespace capwatch::drivers {

namespace {

enum class SimState { Idle, Run, Hold, Alarm, Home };

const char* name_of(SimState s) {
    switch (s) {
    case SimState::Idle: return "Idle";
    case SimState::Run: return "Run";
    case SimState::Hold: return "Hold:0";
    case SimState::Alarm: return "Alarm";
    case SimState::Home: return "Home";
    }
    return "Idle";
}

std::string f3(double v) {
    char b[32];
    std::snprintf(b, sizeof b, "%.3f", v);
    return b;
}

// The G-code words of a line: letter -> number (the last wins; G may repeat).
struct Words {
    std::vector<double> g;
    std::map<char, double> values;
    bool ok = true;
};

Words words_of(const std::string& line) {
    Words w;
    size_t i = 0;
    while (i < line.size()) {
        const char c = static_cast<char>(std::toupper(static_cast<unsigned char>(line[i])));
        if (c == ' ') {
            ++i;
            continue;
        }
        if (c < 'A' || c > 'Z') {
            w.ok = false;
            return w;
        }
        ++i;
        const size_t start = i;
        while (i < line.size() && (std::isdigit(static_cast<unsigned char>(line[i])) || line[i] == '.' ||
                                   line[i] == '-' || line[i] == '+'))
            ++i;
        if (start == i) {
            w.ok = false;
            return w;
        }
        const double v = std::atof(line.substr(start, i - start).c_str());
        if (c == 'G')
            w.g.push_back(v);
        else
            w.values[c] = v;
    }
    return w;
}

} // namespace

struct GrblSim::Model {
    Options opt;
    SimState state = SimState::Idle;
    bool connected = false;
    bool critical = false;      // after ALARM:1/2: nothing but a reset is heard
    bool locked = false;
    bool mute = false;
    double now_s = 0;           // simulated time
    double banner_at_s = -1;    // when the (re)booted board prints its banner
    double pos[3] = {0, 0, 0};  // machine position
    double wco[3] = {0, 0, 0};  // G54
    double feed = 0;
    std::map<int, double> settings;
    std::string rx;             // the line being received
    std::deque<std::string> held_lines; // lines received during a feed hold
    std::string out;            // bytes to send
    long replies = 0;
    int reports = 0;
    // Motion.
    struct Move {
        double from = 0, to = 0, feed = 0, total_s = 0, elapsed_s = 0;
        int number = 0;
        bool fault_done = false;
    };
    std::optional<Move> move;
    std::deque<double> queued;  // machine targets waiting for the planner
    std::deque<double> queued_feed;
    int pending_dwell_oks = 0;
    double home_left_s = 0;
    int moves = 0;
    bool close_now = false;

    int axis() const { return opt.axis == 'X' ? 0 : opt.axis == 'Y' ? 1 : 2; }

    void send(const std::string& line) { out += line + "\r\n"; }
    void reply(const std::string& line) {
        ++replies;
        if (opt.faults.garbage_every_n_lines > 0 && replies % opt.faults.garbage_every_n_lines == 0)
            out += "\x7f\xfe#%garble*&^\r\n";
        send(line);
    }

    void init_settings() {
        const int a = axis();
        settings = {{0, 10},    {1, 25},   {2, 0},   {3, 0},     {4, 0},    {5, 0},     {6, 0},
                    {10, static_cast<double>(opt.status_mask)},   {11, 0.010}, {12, 0.002}, {13, 0},
                    {20, opt.soft_limits ? 1.0 : 0.0},            {21, 0},   {22, opt.homing ? 1.0 : 0.0},
                    {23, 0},    {24, 25},  {25, 500}, {26, 250},  {27, 1},   {30, 1000}, {31, 0}, {32, 0}};
        for (int k = 0; k < 3; ++k) {
            settings[100 + k] = k == a ? opt.steps_per_mm : 250.0;
            settings[110 + k] = k == a ? opt.max_rate_mm_per_min : 500.0;
            settings[120 + k] = k == a ? opt.accel_mm_per_s2 : 10.0;
            settings[130 + k] = k == a ? opt.travel_mm : 200.0;
        }
    }

    // What a reset of any kind drops: motion, the planner, pending replies.
    void drop_motion() {
        move.reset();
        queued.clear();
        queued_feed.clear();
        pending_dwell_oks = 0;
        held_lines.clear();
        rx.clear();
        critical = false;
    }

    // A power-up (the DTR reset on open): position lost, locked when homing is on.
    void boot() {
        state = SimState::Idle;
        drop_motion();
        std::fill(std::begin(pos), std::end(pos), 0.0);
        locked = settings[22] != 0;
        if (locked)
            state = SimState::Alarm;
        banner_at_s = opt.faults.no_banner || opt.faults.dead ? -1 : now_s + opt.boot_s;
    }

    void banner() {
        out += "\r\n";
        send("Grbl 1.1h ['$' for help]");
        if (locked)
            send("[MSG:'$H'|'$X' to unlock]");
    }

    void soft_reset() {
        const bool was_moving = state == SimState::Run || state == SimState::Home ||
                                (state == SimState::Hold && move);
        if (was_moving) {
            send("ALARM:3");
            locked = true;
        }
        if (critical)
            locked = true;
        drop_motion();
        mute = false;
        state = locked ? SimState::Alarm : SimState::Idle;
        banner();
    }

    void status_report() {
        std::string r = std::string("<") + name_of(state) + "|";
        const bool mpos = (static_cast<int>(settings[10]) & 1) != 0;
        double p[3];
        for (int k = 0; k < 3; ++k)
            p[k] = mpos ? pos[k] : pos[k] - wco[k];
        r += std::string(mpos ? "MPos:" : "WPos:") + f3(p[0]) + "," + f3(p[1]) + "," + f3(p[2]);
        if (static_cast<int>(settings[10]) & 2)
            r += "|Bf:15,128";
        r += "|FS:" + std::to_string(move && state == SimState::Run ? static_cast<int>(move->feed) : 0) + ",0";
        if (reports++ % 10 == 0)
            r += "|WCO:" + f3(wco[0]) + "," + f3(wco[1]) + "," + f3(wco[2]);
        send(r + ">");
    }

    double move_time(double distance, double feed_mm_per_min) const {
        const double v = std::min(feed_mm_per_min, settings.at(110 + axis())) / 60.0;
        const double acc = settings.at(120 + axis());
        // Trapezoid, or a triangle when the move is too short to reach v.
        if (distance * acc < v * v)
            return 2.0 * std::sqrt(distance / acc);
        return distance / v + v / acc;
    }

    void start_next_move() {
        if (queued.empty())
            return;
        Move m;
        m.from = pos[axis()];
        m.to = queued.front();
        m.feed = queued_feed.front();
        queued.pop_front();
        queued_feed.pop_front();
        m.total_s = move_time(std::abs(m.to - m.from), m.feed);
        m.number = ++moves;
        if (opt.faults.hang_on_move == m.number)
            mute = true;
        move = m;
        state = SimState::Run;
    }

    void line(const std::string& text) {
        if (mute || critical)
            return;
        if (state == SimState::Hold) { // GRBL answers nothing until resumed
            held_lines.push_back(text);
            return;
        }
        if (opt.faults.error_every_line) {
            reply("error:20");
            return;
        }
        if (text == "$$") {
            for (const auto& [n, v] : settings) {
                const bool integer = v == std::floor(v) && n < 100;
                send("$" + std::to_string(n) + "=" + (integer ? std::to_string(static_cast<int>(v)) : f3(v)));
            }
            reply("ok");
            return;
        }
        if (text == "$#") {
            send("[G54:" + f3(wco[0]) + "," + f3(wco[1]) + "," + f3(wco[2]) + "]");
            for (const char* g : {"G55", "G56", "G57", "G58", "G59", "G28", "G30", "G92"})
                send(std::string("[") + g + ":0.000,0.000,0.000]");
            send("[TLO:0.000]");
            send("[PRB:0.000,0.000,0.000:0]");
            reply("ok");
            return;
        }
        if (text == "$H") {
            if (settings[22] == 0) {
                reply("error:5");
                return;
            }
            state = SimState::Home;
            // Seek at $25 to the switch, then pull off: distance from machine 0.
            home_left_s = std::abs(pos[axis()]) / (settings[25] / 60.0) + 0.5;
            return; // ok when done
        }
        if (text == "$X") {
            if (locked) {
                locked = false;
                state = SimState::Idle;
                send("[MSG:Caution: Unlocked]");
            }
            reply("ok");
            return;
        }
        if (text.size() > 1 && text[0] == '$' && text.find('=') != std::string::npos) {
            if (state != SimState::Idle && state != SimState::Alarm) {
                reply("error:8");
                return;
            }
            const int n = std::atoi(text.c_str() + 1);
            if (!settings.count(n)) {
                reply("error:3");
                return;
            }
            settings[n] = std::atof(text.c_str() + text.find('=') + 1);
            reply("ok");
            return;
        }
        if (!text.empty() && text[0] == '$') {
            reply("error:3");
            return;
        }
        const Words w = words_of(text);
        if (!w.ok) {
            reply("error:1");
            return;
        }
        if (locked) {
            reply("error:9");
            return;
        }
        const char ax = opt.axis;
        const bool g10 = std::find(w.g.begin(), w.g.end(), 10.0) != w.g.end();
        const bool g4 = std::find(w.g.begin(), w.g.end(), 4.0) != w.g.end();
        const bool g1 = std::find(w.g.begin(), w.g.end(), 1.0) != w.g.end() ||
                        std::find(w.g.begin(), w.g.end(), 0.0) != w.g.end();
        if (g10) {
            if (!w.values.count('L') || w.values.at('L') != 2 || !w.values.count('P')) {
                reply("error:20");
                return;
            }
            for (int k = 0; k < 3; ++k)
                if (w.values.count(static_cast<char>('X' + k)))
                    wco[k] = w.values.at(static_cast<char>('X' + k));
            reply("ok");
            return;
        }
        if (w.values.count('F'))
            feed = w.values.at('F');
        if (g4) {
            if (move || !queued.empty() || state == SimState::Home)
                ++pending_dwell_oks; // the dwell waits for the planner to empty
            else
                reply("ok");
            return;
        }
        if (g1 && w.values.count(ax)) {
            if (feed <= 0) {
                reply("error:22");
                return;
            }
            const double target = w.values.at(ax) + wco[axis()];
            if (settings[20] != 0 && (target > 1e-6 || target < -settings[130 + axis()] - 1e-6)) {
                send("ALARM:2");
                send("[MSG:Reset to continue]");
                critical = true;
                locked = true;
                state = SimState::Alarm;
                return;
            }
            queued.push_back(target);
            queued_feed.push_back(feed);
            if (!move)
                start_next_move();
            reply("ok");
            return;
        }
        // Modal-only lines (G90 G21), anything else GRBL would accept.
        if (!w.g.empty() || !w.values.empty()) {
            reply("ok");
            return;
        }
        reply("error:20");
    }

    void realtime(char c) {
        if (c == grbl::kSoftReset) {
            mute = false; // a reset wakes a hung board
            soft_reset();
            return;
        }
        if (mute)
            return;
        if (c == grbl::kStatusQuery) {
            if (state != SimState::Home) // GRBL sends no reports while homing
                status_report();
        } else if (c == grbl::kFeedHold) {
            if (state == SimState::Run)
                state = SimState::Hold;
        } else if (c == grbl::kCycleStart) {
            if (state == SimState::Hold) {
                state = move ? SimState::Run : SimState::Idle;
                while (!held_lines.empty() && state != SimState::Hold) {
                    const std::string l = held_lines.front();
                    held_lines.pop_front();
                    line(l);
                }
            }
        }
    }

    void receive(const char* data, size_t n) {
        if (opt.faults.dead)
            return;
        for (size_t i = 0; i < n; ++i) {
            const char c = data[i];
            if (c == grbl::kStatusQuery || c == grbl::kFeedHold || c == grbl::kCycleStart || c == grbl::kSoftReset) {
                realtime(c);
            } else if (c == '\n' || c == '\r') {
                if (!rx.empty())
                    line(rx);
                rx.clear();
            } else if (rx.size() < grbl::kRxBufferBytes) {
                rx.push_back(c);
            } else if (!mute && !critical) { // GRBL's own overflow answer
                rx.clear();
                reply("error:11");
            }
        }
    }

    void advance(double dt) {
        now_s += dt;
        if (banner_at_s >= 0 && now_s >= banner_at_s) {
            banner_at_s = -1;
            banner();
        }
        if (state == SimState::Home) {
            home_left_s -= dt;
            if (home_left_s <= 0) {
                pos[axis()] = 0.0; // machine zero at the switch (after pull-off)
                state = SimState::Idle;
                locked = false;
                if (!mute)
                    reply("ok");
                flush_dwells();
            }
            return;
        }
        if (!move || state != SimState::Run)
            return;
        Move& m = *move;
        m.elapsed_s += dt;
        const double share = std::min(1.0, m.elapsed_s / std::max(1e-9, m.total_s));
        pos[axis()] = m.from + (m.to - m.from) * share;
        if (share >= 0.5 && !m.fault_done) {
            m.fault_done = true;
            const GrblSimFaults& f = opt.faults;
            if (f.alarm_on_move == m.number || (f.alarm_every_move && f.alarm_on_move > 0 && m.number > f.alarm_on_move)) {
                send("ALARM:1");
                send("[MSG:Reset to continue]");
                critical = true;
                locked = true;
                state = SimState::Alarm;
                move.reset();
                queued.clear();
                pending_dwell_oks = 0;
                return;
            }
            if (f.close_on_move == m.number) {
                close_now = true;
                return;
            }
            if (f.hold_on_move == m.number) {
                state = SimState::Hold;
                return;
            }
        }
        if (share >= 1.0) {
            const double dir = m.to >= m.from ? 1.0 : -1.0;
            pos[axis()] = m.to - dir * std::min(opt.faults.off_target_mm, std::abs(m.to - m.from));
            move.reset();
            state = SimState::Idle;
            start_next_move();
            if (!move)
                flush_dwells();
        }
    }

    void flush_dwells() {
        for (; pending_dwell_oks > 0; --pending_dwell_oks)
            if (!mute)
                reply("ok");
    }
};

GrblSim::GrblSim(Options options) : m_opt(std::move(options)), m_model(std::make_unique<Model>()) {
    PtyPair pty = open_pty(); // the driver opens the slave by path; until then the master sees a hang-up
    const int master = pty.master.get();
    m_master = std::move(pty.master);
    m_slave_path = pty.slave_path;
    ::fcntl(master, F_SETFL, ::fcntl(master, F_GETFL) | O_NONBLOCK);
    m_model->opt = m_opt;
    m_model->init_settings();
    m_thread = std::thread([this] { run(); });
}

GrblSim::~GrblSim() {
    m_quit = true;
    if (m_thread.joinable())
        m_thread.join();
}

double GrblSim::machine_position_mm() const {
    std::lock_guard lock(m_mutex);
    return m_model->pos[m_model->axis()];
}

std::string GrblSim::state_name() const {
    std::lock_guard lock(m_mutex);
    return name_of(m_model->state);
}

void GrblSim::set_faults(const GrblSimFaults& faults) {
    std::lock_guard lock(m_mutex);
    m_model->opt.faults = faults;
}

void GrblSim::run() {
    using Clock = std::chrono::steady_clock;
    auto last = Clock::now();
    while (!m_quit) {
        pollfd p{m_master.get(), POLLIN, 0};
        ::poll(&p, 1, 1);
        const auto t = Clock::now();
        const double dt = std::chrono::duration<double>(t - last).count() * m_opt.speedup;
        last = t;
        std::lock_guard lock(m_mutex);
        Model& m = *m_model;
        const bool hung_up = (p.revents & POLLHUP) != 0;
        if (hung_up) {
            m.connected = false;
            m.out.clear();
            std::this_thread::sleep_for(std::chrono::milliseconds(2));
            m.now_s += dt;
            continue;
        }
        if (!m.connected) { // the slave was opened: DTR pulses, the board reboots
            m.connected = true;
            m.boot();
            m_resets++;
        }
        if (p.revents & POLLIN) {
            char buf[512];
            const ssize_t n = ::read(m_master.get(), buf, sizeof buf);
            if (n > 0) {
                const int resets_before = std::count(buf, buf + n, grbl::kSoftReset);
                m.receive(buf, static_cast<size_t>(n));
                m_resets += resets_before;
            }
        }
        const SimState before = m.state;
        m.advance(dt);
        if (before == SimState::Home && m.state == SimState::Idle)
            m_homings++;
        m_moves = m.moves;
        if (m.close_now) {
            m_closed = true; // before the close: the driver sees the hang-up at once
            m_master.reset();
            return;
        }
        // Out in small pieces: the driver must join lines split across reads.
        while (!m.out.empty()) {
            const size_t chunk = std::min<size_t>(m.out.size(), 7);
            const ssize_t w = ::write(m_master.get(), m.out.data(), chunk);
            if (w <= 0)
                break;
            m.out.erase(0, static_cast<size_t>(w));
        }
    }
}

} // namespace capwatch::drivers
