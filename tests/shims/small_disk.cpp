// An LD_PRELOAD shim that makes CAPWATCH_SMALLDISK_ROOT a file system of
// CAPWATCH_SMALLDISK_BYTES, for the full-disk test where no tmpfs can be
// mounted (no CAP_SYS_ADMIN). statvfs() under the root reports what its
// files leave free (support/tree_bytes.h); a write, pwrite, writev, fwrite,
// ftruncate or fallocate that would grow a file under the root past the
// capacity fails with ENOSPC, as the kernel's would.
//
// What it does not cover: writes from inside libc that bypass its exported
// symbols (stdio's own flush of a buffer filled by an fwrite the shim
// allowed is fine; a putc loop is not seen), mmap writes, and metadata
// blocks (directories take no space here).
#include "tree_bytes.h"

#include <cerrno>
#include <climits>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>

#include <dlfcn.h>
#include <fcntl.h>
#include <sys/statvfs.h>
#include <sys/uio.h>
#include <unistd.h>

namespace {

struct Disk {
    bool active = false;
    std::string root; // realpath, no trailing slash
    std::uintmax_t capacity = 0;
};

const Disk& disk() {
    static const Disk d = [] {
        Disk out;
        const char* root = std::getenv("CAPWATCH_SMALLDISK_ROOT");
        const char* bytes = std::getenv("CAPWATCH_SMALLDISK_BYTES");
        char resolved[PATH_MAX];
        if (root == nullptr || bytes == nullptr || ::realpath(root, resolved) == nullptr)
            return out;
        out.active = true;
        out.root = resolved;
        out.capacity = std::strtoull(bytes, nullptr, 10);
        return out;
    }();
    return d;
}

template <typename Fn>
Fn next(const char* name) {
    return reinterpret_cast<Fn>(::dlsym(RTLD_NEXT, name));
}

bool under_root(const std::string& path) {
    const std::string& root = disk().root;
    return path.compare(0, root.size(), root) == 0 && (path.size() == root.size() || path[root.size()] == '/');
}

bool fd_under_root(int fd) {
    if (!disk().active)
        return false;
    char buf[PATH_MAX];
    const std::string link = "/proc/self/fd/" + std::to_string(fd);
    const ssize_t n = ::readlink(link.c_str(), buf, sizeof buf - 1);
    if (n <= 0)
        return false;
    return under_root(std::string(buf, static_cast<size_t>(n)));
}

// Whether growing the file behind `fd` to `end` bytes still fits.
bool fits(int fd, std::uintmax_t end) {
    if (!fd_under_root(fd))
        return true;
    struct stat st {};
    if (::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode))
        return true;
    const std::uintmax_t now = capwatch::testing::page_rounded(static_cast<std::uintmax_t>(st.st_size));
    const std::uintmax_t after = capwatch::testing::page_rounded(end);
    if (after <= now)
        return true;
    return capwatch::testing::tree_bytes(disk().root.c_str()) + (after - now) <= disk().capacity;
}

std::uintmax_t end_at_position(int fd, size_t len) {
    const int flags = ::fcntl(fd, F_GETFL);
    off_t at = 0;
    if (flags >= 0 && (flags & O_APPEND) != 0) {
        struct stat st {};
        at = ::fstat(fd, &st) == 0 ? st.st_size : 0;
    } else {
        at = ::lseek(fd, 0, SEEK_CUR);
        if (at < 0)
            at = 0;
    }
    return static_cast<std::uintmax_t>(at) + len;
}

void fake_statvfs(const char* path, struct statvfs* out) {
    char resolved[PATH_MAX];
    if (!disk().active || ::realpath(path, resolved) == nullptr || !under_root(resolved))
        return;
    const std::uintmax_t used = capwatch::testing::tree_bytes(disk().root.c_str());
    const std::uintmax_t free = used < disk().capacity ? disk().capacity - used : 0;
    out->f_bsize = out->f_frsize = capwatch::testing::kPageBytes;
    out->f_blocks = disk().capacity / capwatch::testing::kPageBytes;
    out->f_bfree = out->f_bavail = free / capwatch::testing::kPageBytes;
}

} // namespace

extern "C" {

ssize_t write(int fd, const void* buf, size_t len) {
    static const auto real = next<ssize_t (*)(int, const void*, size_t)>("write");
    if (!fits(fd, end_at_position(fd, len))) {
        errno = ENOSPC;
        return -1;
    }
    return real(fd, buf, len);
}

ssize_t pwrite(int fd, const void* buf, size_t len, off_t at) {
    static const auto real = next<ssize_t (*)(int, const void*, size_t, off_t)>("pwrite");
    if (!fits(fd, static_cast<std::uintmax_t>(at) + len)) {
        errno = ENOSPC;
        return -1;
    }
    return real(fd, buf, len, at);
}

ssize_t pwrite64(int fd, const void* buf, size_t len, off64_t at) {
    static const auto real = next<ssize_t (*)(int, const void*, size_t, off64_t)>("pwrite64");
    if (!fits(fd, static_cast<std::uintmax_t>(at) + len)) {
        errno = ENOSPC;
        return -1;
    }
    return real(fd, buf, len, at);
}

ssize_t writev(int fd, const struct iovec* iov, int count) {
    static const auto real = next<ssize_t (*)(int, const struct iovec*, int)>("writev");
    size_t len = 0;
    for (int i = 0; i < count; ++i)
        len += iov[i].iov_len;
    if (!fits(fd, end_at_position(fd, len))) {
        errno = ENOSPC;
        return -1;
    }
    return real(fd, iov, count);
}

size_t fwrite(const void* buf, size_t size, size_t n, FILE* f) {
    static const auto real = next<size_t (*)(const void*, size_t, size_t, FILE*)>("fwrite");
    const off_t at = ::ftello(f);
    if (at >= 0 && !fits(::fileno(f), static_cast<std::uintmax_t>(at) + size * n)) {
        errno = ENOSPC;
        return 0;
    }
    return real(buf, size, n, f);
}

int ftruncate(int fd, off_t len) {
    static const auto real = next<int (*)(int, off_t)>("ftruncate");
    if (!fits(fd, static_cast<std::uintmax_t>(len))) {
        errno = ENOSPC;
        return -1;
    }
    return real(fd, len);
}

int fallocate(int fd, int mode, off_t at, off_t len) {
    static const auto real = next<int (*)(int, int, off_t, off_t)>("fallocate");
    if (!fits(fd, static_cast<std::uintmax_t>(at + len))) {
        errno = ENOSPC;
        return -1;
    }
    return real(fd, mode, at, len);
}

int statvfs(const char* path, struct statvfs* out) {
    static const auto real = next<int (*)(const char*, struct statvfs*)>("statvfs");
    const int rc = real(path, out);
    if (rc == 0)
        fake_statvfs(path, out);
    return rc;
}

int statvfs64(const char* path, struct statvfs64* out) {
    static const auto real = next<int (*)(const char*, struct statvfs64*)>("statvfs64");
    const int rc = real(path, out);
    if (rc == 0)
        fake_statvfs(path, reinterpret_cast<struct statvfs*>(out));
    return rc;
}

} // extern "C"
