#include "capwatch/drivers/grbl_rail.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <thread>

namespace capwatch::drivers {

using grbl::MachineState;
using grbl::Reply;

namespace {

std::string fixed(double v, int decimals = 3) {
    char buf[64];
    std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
    return buf;
}

int axis_index(char axis) { return axis == 'X' ? 0 : axis == 'Y' ? 1 : 2; }

bool moving(MachineState s) { return s == MachineState::Run || s == MachineState::Jog || s == MachineState::Home; }

} // namespace

GrblRail::GrblRail(StreamOpener open, RailOptions options, RailLog log)
    : m_open(std::move(open)), m_opt(std::move(options)), m_log(std::move(log)) {
    if (m_opt.axis != 'X' && m_opt.axis != 'Y' && m_opt.axis != 'Z')
        throw std::invalid_argument(std::string("rail axis must be X, Y or Z, not ") + m_opt.axis);
    if (!(m_opt.travel_mm > 0) || !(m_opt.feed_mm_per_min > 0) || !(m_opt.accel_mm_per_s2 > 0))
        throw std::invalid_argument("rail travel, feed and acceleration must be positive");
}

std::string GrblRail::describe() const {
    return "GRBL " + (m_version.empty() ? std::string("?") : m_version) + " on " +
           (m_stream ? m_stream->name() : m_opt.port) + ", axis " + m_opt.axis;
}

double GrblRail::work_of(double rail_mm) const { return m_opt.home_at_max ? rail_mm : -rail_mm; }
// (+ 0.0 turns -0.0 into 0.0, which reads better in a log.)
double GrblRail::rail_of(double work) const { return (m_opt.home_at_max ? work : -work) + 0.0; }

GrblRail::Clock::time_point GrblRail::after(double seconds) const {
    return Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds));
}

void GrblRail::fail_serial(const SerialError& e) const {
    fail(e.disconnected() ? RailError::Kind::Disconnected : RailError::Kind::Timeout, e.what());
}

void GrblRail::note(const std::string& line) const {
    if (m_log)
        m_log(line);
}

void GrblRail::fail(RailError::Kind kind, const std::string& what) const {
    throw RailError(kind, "rail (" + (m_stream ? m_stream->name() : m_opt.port) + "): " + what);
}

// --- I/O -------------------------------------------------------------------

void GrblRail::send_line(const std::string& line) {
    try {
        m_stream->write_all(line + "\n", std::chrono::milliseconds(1000));
    } catch (const SerialError& e) {
        fail_serial(e);
    }
}

void GrblRail::send_realtime(char c) {
    try {
        m_stream->write_all(std::string_view(&c, 1), std::chrono::milliseconds(500));
    } catch (const SerialError& e) {
        fail_serial(e);
    }
}

std::optional<Reply> GrblRail::next_reply(Clock::time_point deadline) {
    for (;;) {
        if (auto line = m_splitter.next()) {
            Reply r = grbl::parse_line(*line);
            switch (r.kind) {
            case Reply::Kind::Status:
                if (r.status.wco)
                    m_wco = *r.status.wco;
                m_last = r.status;
                break;
            case Reply::Kind::Message:
                if (r.text.find("to unlock") != std::string::npos)
                    m_locked = true;
                if (r.text.rfind("MSG:", 0) == 0) // not the $# offsets and other listings
                    note("GRBL: [" + r.text + "]");
                break;
            case Reply::Kind::Alarm:
                m_locked = true;
                m_homed = false;
                note("GRBL: " + grbl::describe_alarm(r.code));
                break;
            case Reply::Kind::Garbage:
                m_heard = r.text.substr(0, 60);
                break;
            default:
                break;
            }
            return r;
        }
        const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now());
        if (left.count() <= 0)
            return std::nullopt;
        char buf[256];
        size_t n = 0;
        try {
            n = m_stream->read_some(buf, sizeof buf, std::min(left, std::chrono::milliseconds(50)));
        } catch (const SerialError& e) {
            fail_serial(e);
        }
        m_splitter.feed(std::string_view(buf, n));
    }
}

void GrblRail::await_ok(const std::string& line, Clock::time_point deadline, bool poll_status) {
    auto next_poll = Clock::now();
    for (;;) {
        if (poll_status && Clock::now() >= next_poll) {
            send_realtime(grbl::kStatusQuery);
            next_poll = after(m_opt.status_poll_s);
        }
        const auto slice = poll_status ? std::min(deadline, next_poll) : deadline;
        const std::optional<Reply> r = next_reply(slice);
        if (!r) {
            if (Clock::now() < deadline)
                continue;
            std::string why = "no ok for '" + line + "' in time";
            if (m_last)
                why += std::string(" (last state ") + grbl::to_string(m_last->state) + ")";
            if (!m_heard.empty())
                why += " (heard '" + m_heard + "')";
            fail(RailError::Kind::Timeout, why);
        }
        switch (r->kind) {
        case Reply::Kind::Ok:
            return;
        case Reply::Kind::Error:
            fail(RailError::Kind::Rejected, "'" + line + "' answered " + grbl::describe_error(r->code));
        case Reply::Kind::Alarm:
            fail(RailError::Kind::Alarm, grbl::describe_alarm(r->code) + " during '" + line + "'");
        case Reply::Kind::Banner:
            fail(RailError::Kind::Protocol, "the controller reset itself during '" + line + "'");
        default:
            break; // status, messages, settings, garbage: read on
        }
    }
}

grbl::StatusReport GrblRail::query_status(Clock::time_point deadline) {
    send_realtime(grbl::kStatusQuery);
    for (;;) {
        const std::optional<Reply> r = next_reply(deadline);
        if (!r)
            fail(RailError::Kind::Timeout, "no status report in reply to '?'" +
                                               (m_heard.empty() ? std::string() : " (heard '" + m_heard + "')"));
        if (r->kind == Reply::Kind::Status)
            return r->status;
        if (r->kind == Reply::Kind::Alarm)
            fail(RailError::Kind::Alarm, grbl::describe_alarm(r->code));
    }
}

std::optional<double> GrblRail::position_of(const grbl::StatusReport& s) const {
    if (s.wpos)
        return rail_of(s.wpos->axis(m_opt.axis));
    if (s.mpos)
        return rail_of(s.mpos->axis(m_opt.axis) - m_wco.axis(m_opt.axis));
    return std::nullopt;
}

// --- bring-up ----------------------------------------------------------------

void GrblRail::connect() {
    m_stream.reset();
    m_splitter.clear();
    try {
        m_stream = m_open();
    } catch (const SerialError& e) {
        fail(RailError::Kind::Disconnected, e.what());
    }
    wait_banner();
}

void GrblRail::wait_banner() {
    // Opening resets most Arduinos (DTR), and the bootloader takes a second
    // or two; a board without that reset stays silent until a soft reset.
    for (int attempt = 0; attempt < 2; ++attempt) {
        if (attempt == 1) {
            note("no GRBL banner within " + fixed(m_opt.banner_timeout_s, 1) + " s; sending a soft reset");
            m_splitter.clear();
            send_realtime(grbl::kSoftReset);
        }
        const auto deadline = after(m_opt.banner_timeout_s);
        while (const std::optional<Reply> r = next_reply(deadline)) {
            if (r->kind == Reply::Kind::Banner) {
                m_version = r->text;
                if (m_version.rfind("1.1", 0) != 0)
                    m_warnings.push_back("controller reports GRBL " + m_version + "; capwatch speaks GRBL 1.1");
                m_homed = false;
                // "[MSG:'$H'|'$X' to unlock]" follows at once when GRBL starts
                // locked; a short wait catches it.
                const auto settle = after(std::min(0.2, m_opt.banner_timeout_s));
                while (const std::optional<Reply> more = next_reply(settle))
                    (void)more;
                return;
            }
        }
    }
    fail(RailError::Kind::Protocol, "no GRBL banner (\"Grbl 1.1x ['$' for help]\") within " +
                                        fixed(m_opt.banner_timeout_s, 1) + " s, nor after a soft reset" +
                                        (m_heard.empty() ? std::string() : "; heard '" + m_heard + "'"));
}

void GrblRail::read_settings() {
    m_settings.clear();
    send_line("$$");
    const auto deadline = after(m_opt.reply_timeout_s);
    for (;;) {
        const std::optional<Reply> r = next_reply(deadline);
        if (!r)
            fail(RailError::Kind::Timeout, "no reply to '$$' in time");
        if (r->kind == Reply::Kind::Setting)
            m_settings[r->code] = r->value;
        else if (r->kind == Reply::Kind::Ok)
            break;
        else if (r->kind == Reply::Kind::Error)
            fail(RailError::Kind::Rejected, "'$$' answered " + grbl::describe_error(r->code));
    }
    if (m_settings.empty())
        fail(RailError::Kind::Protocol, "'$$' listed no settings");
}

void GrblRail::check_settings() {
    const int a = axis_index(m_opt.axis);
    struct Want {
        int number;
        double value;
        const char* what;
        bool at_least; // enough when at least this (else equal within 0.1 %)
    };
    const Want wants[] = {
        {100 + a, m_opt.steps_per_mm, "steps per mm", false},
        {110 + a, m_opt.feed_mm_per_min, "max rate, mm/min", true},
        {120 + a, m_opt.accel_mm_per_s2, "acceleration, mm/s^2", true},
        {130 + a, m_opt.travel_mm, "max travel, mm", true},
        {22, m_opt.homing ? 1.0 : 0.0, "homing cycle enabled", false},
    };
    for (const Want& w : wants) {
        const auto it = m_settings.find(w.number);
        if (it == m_settings.end()) {
            m_warnings.push_back("$" + std::to_string(w.number) + " (" + w.what + ") not reported");
            continue;
        }
        const double have = it->second;
        const bool ok = w.at_least ? have >= w.value * 0.999 : std::abs(have - w.value) <= 1e-3 * std::max(1.0, w.value);
        if (ok)
            continue;
        const std::string text = "$" + std::to_string(w.number) + " (" + w.what + ") is " + fixed(have) +
                                 ", the config wants " + (w.at_least ? "at least " : "") + fixed(w.value);
        if (m_opt.write_settings) {
            const std::string line = "$" + std::to_string(w.number) + "=" + fixed(w.value);
            send_line(line);
            await_ok(line, after(m_opt.reply_timeout_s), false);
            m_settings[w.number] = w.value;
            note(text + "; written");
        } else {
            m_warnings.push_back(text);
        }
    }
    const auto soft = m_settings.find(20);
    if (soft != m_settings.end() && soft->second != 0 && !m_opt.homing)
        m_warnings.push_back("$20 soft limits are on but homing is off: GRBL refuses soft limits without homing");
    for (const std::string& w : m_warnings)
        note("rail settings: " + w);
}

void GrblRail::read_offsets() {
    // WCO = G54 + G92 (+ TLO on Z): needed when $10 makes GRBL report MPos,
    // until a report carries WCO itself.
    send_line("$#");
    grbl::Vec3 g54, g92;
    double tlo = 0;
    const auto deadline = after(m_opt.reply_timeout_s);
    for (;;) {
        const std::optional<Reply> r = next_reply(deadline);
        if (!r)
            fail(RailError::Kind::Timeout, "no reply to '$#' in time");
        if (r->kind == Reply::Kind::Ok)
            break;
        if (r->kind == Reply::Kind::Error)
            fail(RailError::Kind::Rejected, "'$#' answered " + grbl::describe_error(r->code));
        if (r->kind != Reply::Kind::Message)
            continue;
        auto vec = [&](const char* key, grbl::Vec3& out) {
            const std::string k = std::string(key) + ":";
            if (r->text.rfind(k, 0) != 0)
                return;
            if (const auto v = grbl::parse_vec3(r->text.substr(k.size())))
                out = *v;
        };
        vec("G54", g54);
        vec("G92", g92);
        if (r->text.rfind("TLO:", 0) == 0)
            tlo = std::atof(r->text.c_str() + 4);
    }
    m_wco = {g54.x + g92.x, g54.y + g92.y, g54.z + g92.z + tlo};
}

void GrblRail::unlock_or_fail(const std::string& why) {
    if (!m_opt.allow_unlock)
        fail(RailError::Kind::Alarm, why + "; homing is off and the config does not allow '$X'");
    note("unlocking with $X (" + why + ")");
    send_line("$X");
    await_ok("$X", after(m_opt.reply_timeout_s), false);
    m_locked = false;
}

void GrblRail::init(bool ready) {
    m_warnings.clear();
    connect();
    read_settings();
    check_settings();
    read_offsets();
    if (!ready) {
    } else if (m_opt.homing)
        home();
    else if (m_locked)
        unlock_or_fail("the controller starts locked");
    m_last = query_status(after(m_opt.reply_timeout_s));
}

void GrblRail::home() {
    // GRBL sends no status report while homing: wait for the ok alone.
    send_line("$H");
    await_ok("$H", after(m_opt.homing_timeout_s), false);
    m_locked = false;
    // Work coordinates = rail mm (or its negative): the homing switch is
    // machine 0, and GRBL's envelope after homing is [-$130, 0].
    const double offset = m_opt.home_at_max ? -m_opt.travel_mm : 0.0;
    const std::string line = std::string("G10 L2 P1 ") + m_opt.axis + fixed(offset);
    send_line(line);
    await_ok(line, after(m_opt.reply_timeout_s), false);
    read_offsets();
    m_homed = true;
    note("rail homed");
}

// --- motion ------------------------------------------------------------------

void GrblRail::move_once(double rail_mm) {
    if (m_locked)
        fail(RailError::Kind::Alarm, "the controller is locked after an alarm");
    const double from = m_last ? position_of(*m_last).value_or(0.0) : 0.0;
    const double distance = std::abs(rail_mm - from);
    const double v = m_opt.feed_mm_per_min / 60.0;
    // Trapezoid: distance at speed plus the time lost accelerating and braking.
    const double expected_s = distance / v + v / m_opt.accel_mm_per_s2;
    const auto deadline = after(1.5 * expected_s + 2.0);

    const std::string move =
        std::string("G90 G21 G1 ") + m_opt.axis + fixed(work_of(rail_mm)) + " F" + fixed(m_opt.feed_mm_per_min, 0);
    send_line(move);
    await_ok(move, after(m_opt.reply_timeout_s), false); // queued
    send_line("G4 P0");
    await_ok("G4 P0", deadline, true); // its ok: the motion is done
    // Confirm: Idle at the target. A report can lag the dwell's ok; ask
    // for a short while, not the whole move's time.
    const auto confirm_by = after(std::max(0.5, 5 * m_opt.status_poll_s));
    for (;;) {
        const grbl::StatusReport s = query_status(after(m_opt.reply_timeout_s));
        m_last = s;
        const std::optional<double> at = position_of(s);
        if (s.state == MachineState::Alarm)
            fail(RailError::Kind::Alarm, "controller in alarm after the move to " + fixed(rail_mm, 1) + " mm");
        if (s.state == MachineState::Idle && at && std::abs(*at - rail_mm) <= m_opt.position_tolerance_mm)
            return;
        if (Clock::now() > confirm_by)
            fail(RailError::Kind::OffTarget, "stopped " + std::string(grbl::to_string(s.state)) + " at " +
                                                 (at ? fixed(*at, 3) : std::string("?")) + " mm, sent to " +
                                                 fixed(rail_mm, 3) + " mm");
        std::this_thread::sleep_for(std::chrono::duration<double>(m_opt.status_poll_s));
    }
}

void GrblRail::move_to(double rail_mm) {
    if (!std::isfinite(rail_mm) || rail_mm < -1e-9 || rail_mm > m_opt.travel_mm + 1e-9)
        throw RailError(RailError::Kind::Refused, "rail: target " + fixed(rail_mm, 3) + " mm is outside [0, " +
                                                      fixed(m_opt.travel_mm, 1) + "] mm; nothing sent");
    if (!m_stream)
        fail(RailError::Kind::Disconnected, "not connected (init() first)");
    try {
        move_once(rail_mm);
        return;
    } catch (const RailError& e) {
        note(std::string("move to ") + fixed(rail_mm, 1) + " mm failed: " + e.what() + "; recovering");
        recover(e.what());
    }
    try {
        move_once(rail_mm);
    } catch (const RailError&) {
        stop();
        throw;
    }
}

void GrblRail::recover(const std::string& why) {
    try {
        if (m_last && moving(m_last->state)) {
            send_realtime(grbl::kFeedHold);
            std::this_thread::sleep_for(std::chrono::milliseconds(100));
        }
        m_splitter.clear();
        send_realtime(grbl::kSoftReset);
        wait_banner();
    } catch (const RailError& e) {
        if (e.kind() != RailError::Kind::Disconnected && e.kind() != RailError::Kind::Protocol &&
            e.kind() != RailError::Kind::Timeout)
            throw;
        // The line is gone or the controller mute: reopen it once (a
        // replugged board comes back; DTR resets it).
        note(std::string("reopening the rail's line: ") + e.what());
        try {
            connect();
        } catch (const RailError& again) {
            throw RailError(again.kind(), std::string(again.what()) + " (after: " + why + ")");
        }
    }
    if (m_opt.homing)
        home();
    else if (m_locked)
        unlock_or_fail("locked after: " + why);
    m_last = query_status(after(m_opt.reply_timeout_s));
}

RailStatus GrblRail::status() {
    if (!m_stream)
        fail(RailError::Kind::Disconnected, "not connected (init() first)");
    const grbl::StatusReport s = query_status(after(m_opt.reply_timeout_s));
    m_last = s;
    RailStatus out;
    out.state = grbl::to_string(s.state);
    if (s.substate >= 0)
        out.state += ":" + std::to_string(s.substate);
    out.position_mm = position_of(s).value_or(std::nan(""));
    out.homed = m_homed;
    return out;
}

void GrblRail::stop() noexcept {
    if (!m_stream)
        return;
    try {
        // A feed hold decelerates without losing position; the reset then
        // clears the planner so nothing queued runs later.
        send_realtime(grbl::kFeedHold);
        std::this_thread::sleep_for(std::chrono::milliseconds(100));
        send_realtime(grbl::kSoftReset);
        m_homed = false;
        m_last.reset();
    } catch (...) {
        // The line may be gone; a dead controller is stopped.
    }
}

} // namespace capwatch::drivers
