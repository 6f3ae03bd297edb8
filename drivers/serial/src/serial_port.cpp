#include "capwatch/drivers/serial_port.h"

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <utility>

#include <cstdlib>

#include <fcntl.h>
#include <poll.h>
#include <sys/file.h>
#include <sys/ioctl.h>
#include <termios.h>
#include <unistd.h>

namespace capwatch::drivers {

UniqueFd& UniqueFd::operator=(UniqueFd&& o) noexcept {
    if (this != &o)
        reset(o.release());
    return *this;
}

void UniqueFd::reset(int fd) {
    if (m_fd >= 0)
        ::close(m_fd);
    m_fd = fd;
}

namespace {

speed_t speed_of(int baud) {
    switch (baud) {
    case 9600: return B9600;
    case 19200: return B19200;
    case 38400: return B38400;
    case 57600: return B57600;
    case 115200: return B115200;
    case 230400: return B230400;
    case 460800: return B460800;
    case 921600: return B921600;
    default: return B0;
    }
}

// The errors by which a tty says its device is gone.
bool is_disconnect(int err) { return err == EIO || err == ENXIO || err == ENODEV || err == EPIPE; }

// poll() for `events` with EINTR retried against the same deadline.
int wait_for(int fd, short events, std::chrono::milliseconds timeout, short& revents) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    for (;;) {
        const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
        pollfd p{fd, events, 0};
        const int rc = ::poll(&p, 1, static_cast<int>(std::max<long long>(0, left.count())));
        if (rc < 0 && errno == EINTR)
            continue;
        revents = p.revents;
        return rc;
    }
}

} // namespace

PtyPair open_pty() {
    PtyPair p;
    p.master.reset(::posix_openpt(O_RDWR | O_NOCTTY | O_CLOEXEC));
    if (!p.master || ::grantpt(p.master.get()) != 0 || ::unlockpt(p.master.get()) != 0)
        throw SerialError(std::string("cannot create a pseudo-terminal: ") + std::strerror(errno), false);
    char name[128] = {};
    if (::ptsname_r(p.master.get(), name, sizeof name) != 0)
        throw SerialError(std::string("ptsname: ") + std::strerror(errno), false);
    p.slave_path = name;
    // Raw on the slave side, as a USB CDC line is; the setting outlives this
    // open because the master stays open.
    UniqueFd slave(::open(name, O_RDWR | O_NOCTTY | O_CLOEXEC));
    if (!slave)
        throw SerialError(p.slave_path + ": cannot open: " + std::strerror(errno), false);
    termios tio{};
    ::tcgetattr(slave.get(), &tio);
    ::cfmakeraw(&tio);
    ::tcsetattr(slave.get(), TCSANOW, &tio);
    return p;
}

SerialPort SerialPort::open(const std::string& path, int baud) {
    const speed_t speed = speed_of(baud);
    if (speed == B0)
        throw SerialError(path + ": unsupported baud rate " + std::to_string(baud), false);
    UniqueFd fd(::open(path.c_str(), O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC));
    if (!fd) {
        const int err = errno;
        std::string hint;
        if (err == EACCES)
            hint = " (is the user in the dialout group?)";
        else if (err == EBUSY)
            hint = " (in use by another process)";
        throw SerialError(path + ": cannot open: " + std::strerror(err) + hint, err == ENOENT || err == ENXIO);
    }
    if (::flock(fd.get(), LOCK_EX | LOCK_NB) != 0)
        throw SerialError(path + ": in use by another process (flock: " + std::strerror(errno) + ")", false);
    termios tio{};
    if (::tcgetattr(fd.get(), &tio) != 0)
        throw SerialError(path + ": not a serial line (tcgetattr: " + std::strerror(errno) + ")", false);
    if (::ioctl(fd.get(), TIOCEXCL) != 0)
        throw SerialError(path + ": TIOCEXCL: " + std::strerror(errno), false);
    ::cfmakeraw(&tio);
    tio.c_cflag &= ~static_cast<tcflag_t>(CSTOPB | PARENB | CRTSCTS | CSIZE);
    tio.c_cflag |= CS8 | CLOCAL | CREAD;
    tio.c_cc[VMIN] = 0;
    tio.c_cc[VTIME] = 0;
    ::cfsetispeed(&tio, speed);
    ::cfsetospeed(&tio, speed);
    if (::tcsetattr(fd.get(), TCSANOW, &tio) != 0)
        throw SerialError(path + ": cannot set " + std::to_string(baud) + " 8N1 raw: " + std::strerror(errno), false);
    ::tcflush(fd.get(), TCIOFLUSH);
    return SerialPort(std::move(fd), path);
}

void SerialPort::fail(const char* what, int err) const {
    throw SerialError(m_path + ": " + what + ": " + std::strerror(err), is_disconnect(err));
}

void SerialPort::write_all(std::string_view bytes, std::chrono::milliseconds timeout) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (!bytes.empty()) {
        const ssize_t n = ::write(m_fd.get(), bytes.data(), bytes.size());
        if (n > 0) {
            bytes.remove_prefix(static_cast<size_t>(n));
            continue;
        }
        if (n < 0 && errno == EINTR)
            continue;
        if (n < 0 && errno != EAGAIN)
            fail("write", errno);
        const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
        short revents = 0;
        if (left.count() <= 0 || wait_for(m_fd.get(), POLLOUT, left, revents) == 0)
            throw SerialError(m_path + ": write timed out (the device takes no data)", false);
        if (revents & (POLLHUP | POLLERR))
            throw SerialError(m_path + ": hung up", true);
    }
}

size_t SerialPort::read_some(char* buf, size_t max, std::chrono::milliseconds timeout) {
    short revents = 0;
    const int rc = wait_for(m_fd.get(), POLLIN, timeout, revents);
    if (rc < 0)
        fail("poll", errno);
    if (rc == 0)
        return 0;
    for (;;) {
        const ssize_t n = ::read(m_fd.get(), buf, max);
        if (n > 0)
            return static_cast<size_t>(n);
        if (n < 0 && errno == EINTR)
            continue;
        if (n < 0 && errno == EAGAIN)
            return 0;
        if (n == 0 || (revents & POLLHUP))
            throw SerialError(m_path + ": hung up (device unplugged or powered off)", true);
        fail("read", errno);
    }
}

void SerialPort::discard_input() { ::tcflush(m_fd.get(), TCIFLUSH); }

} // namespace capwatch::drivers
