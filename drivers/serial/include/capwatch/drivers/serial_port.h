#pragma once
// A serial line to a controller: termios raw 8N1, exclusive, with poll
// timeouts on every read and write. The rail driver speaks through the
// ByteStream interface, so tests can hand it the slave of a pseudo-terminal
// (which is a tty too: the same termios code runs).

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <string_view>

namespace capwatch::drivers {

class SerialError : public std::runtime_error {
public:
    SerialError(const std::string& what, bool disconnected) : std::runtime_error(what), m_disconnected(disconnected) {}
    // The device went away (unplugged, powered off, hung up): the owner may
    // reopen it by path once it is back.
    bool disconnected() const { return m_disconnected; }

private:
    bool m_disconnected;
};

// A move-only owner of a file descriptor.
class UniqueFd {
public:
    UniqueFd() = default;
    explicit UniqueFd(int fd) : m_fd(fd) {}
    UniqueFd(UniqueFd&& o) noexcept : m_fd(o.release()) {}
    UniqueFd& operator=(UniqueFd&& o) noexcept;
    UniqueFd(const UniqueFd&) = delete;
    UniqueFd& operator=(const UniqueFd&) = delete;
    ~UniqueFd() { reset(); }
    int get() const { return m_fd; }
    explicit operator bool() const { return m_fd >= 0; }
    int release() {
        const int fd = m_fd;
        m_fd = -1;
        return fd;
    }
    void reset(int fd = -1);

private:
    int m_fd = -1;
};

// A new pseudo-terminal: the master end, and the slave's path, raw (no
// echo, no line discipline), with the slave not held open, so the master
// sees a hang-up until someone opens the slave (a DTR reset, to GRBL's sim).
struct PtyPair {
    UniqueFd master;
    std::string slave_path;
};
PtyPair open_pty();

class ByteStream {
public:
    virtual ~ByteStream() = default;
    // Writes every byte or throws SerialError (timeout, hang-up).
    virtual void write_all(std::string_view bytes, std::chrono::milliseconds timeout) = 0;
    // Up to `max` bytes into `buf`; 0 when nothing came within `timeout`.
    // Throws SerialError on hang-up or an I/O error.
    virtual size_t read_some(char* buf, size_t max, std::chrono::milliseconds timeout) = 0;
    // Drops whatever was received and not read yet.
    virtual void discard_input() = 0;
    virtual const std::string& name() const = 0;
};

class SerialPort final : public ByteStream {
public:
    // Opens `path` raw 8N1 at `baud` (one of the standard rates), exclusive:
    // TIOCEXCL against other openers and an flock, which also holds against
    // root (TIOCEXCL does not), so two processes never drive one rail.
    // Input pending from before the open is discarded. Throws SerialError
    // naming the path and the reason.
    static SerialPort open(const std::string& path, int baud);

    void write_all(std::string_view bytes, std::chrono::milliseconds timeout) override;
    size_t read_some(char* buf, size_t max, std::chrono::milliseconds timeout) override;
    void discard_input() override;
    const std::string& name() const override { return m_path; }

private:
    SerialPort(UniqueFd fd, std::string path) : m_fd(std::move(fd)), m_path(std::move(path)) {}
    [[noreturn]] void fail(const char* what, int err) const;
    UniqueFd m_fd;
    std::string m_path;
};

} // namespace capwatch::drivers
